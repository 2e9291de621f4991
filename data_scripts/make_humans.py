#!/usr/bin/env python
"""Write a synthetic anny human data set; the same as ``ifmatch data humans`` (see ``--help``).

Example: ``python data_scripts/make_humans.py --out data/humans --n-train 2000 --n-test 100 --seed 0``
"""

from __future__ import annotations

import argparse
import sys

from ifmatch.cli import _one_line
from ifmatch.errors import IfmatchError
from ifmatch.data.humans import add_arguments, run_cli


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_cli(args)
    except (IfmatchError, OSError) as exc:
        print(f"make_humans: error: {_one_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
