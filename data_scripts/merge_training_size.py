#!/usr/bin/env python
"""Merge the tables of several ``ifmatch experiments training-size`` runs into one (sorted by size).

The 100 / 500-body runs were trained on the first bodies of data/humans_cpu, the 1,000 / 2,000-body runs on a
larger folder of the same seed (data/humans_2000; same test bodies under other names, scored on the same
data/bench4 through ``--clean data/humans_cpu``):

    python data_scripts/merge_training_size.py results/training_size_cpu/training_size.json \
        results/training_size_cpu_large/training_size.json --out docs/results/training_size
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ifmatch.studies.training_size import merge_training_size, write_training_size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="training_size.json of each run")
    ap.add_argument("--out", required=True, type=Path, help="folder for training_size.{json,md,csv,png}")
    ap.add_argument("--note", action="append", default=[], help="extra line for the table's notes (repeatable)")
    a = ap.parse_args(argv)
    for p in a.results:
        if not p.is_file():
            raise SystemExit(f"{p}: no such file (run `ifmatch experiments training-size` first)")
    merged = merge_training_size([json.loads(p.read_text()) for p in a.results])
    write_training_size(merged, a.out, notes=a.note)
    print((a.out / "training_size.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
