#!/usr/bin/env python
"""Write the paper's corrupted benchmark variants: a thin wrapper around ``ifmatch data variants``.

Example::

    python data_scripts/make_variants.py --data data/humans --out data/variants --seed 0 \
        --variants clutter,outliers --set clutter.fraction=0.2

See ``ifmatch data variants --help`` and :mod:`ifmatch.data.corrupt`.
"""

import sys

from ifmatch.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["data", "variants", *sys.argv[1:]]))
