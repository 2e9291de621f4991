"""Two `ifmatch evaluate` runs of one method on the same pairs, compared pair by pair.

    python data_scripts/compare_runs.py A/results.csv B/results.csv --labels "shipped,wide" [--method ifmatch]
        [--other-method euclidean] [--out table.md]
    python data_scripts/compare_runs.py A1/results.csv,A2/results.csv B1/results.csv,B2/results.csv ...

A side given as several comma-separated files (e.g. one training recipe under two seeds) is the per-pair mean
over its runs, on the pairs every one of them scored: the comparison of two recipes with the seed averaged out.

For each variant both runs scored: the mean (95% bootstrap interval), median, shares of pairs under 5 and over
15 of each run, and the paired difference B - A on the pairs both scored (95% bootstrap interval; negative: B
is better). Pairs are matched by (variant, source, target), so the two runs must have been drawn with the same
``--pairs`` and ``--seed``. ``--other-method`` takes run B's method from another column (e.g. a baseline
computed in run B's folder). Seeds: bootstrap 10,000 resamples, seed 0.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from ifmatch.eval.metrics import bootstrap_mean_ci, paired_difference, share_above, share_below


def read_rows(path: Path, method: str) -> dict[tuple[str, str, str], float]:
    with open(path, newline="") as f:
        return {(r["variant"], r["source"], r["target"]): float(r["error_x100"])
                for r in csv.DictReader(f) if r["method"] == method and r["status"] == "ok"}


def read_side(paths: list[Path], method: str) -> dict[tuple[str, str, str], float]:
    """One side of the comparison: a run's rows, or the per-pair mean of several runs' (pairs all scored)."""
    runs = [read_rows(p, method) for p in paths]
    keys = set(runs[0]).intersection(*runs[1:])
    return {k: float(np.mean([r[k] for r in runs])) for k in keys}


def _cell(x: np.ndarray) -> str:
    lo, hi = bootstrap_mean_ci(x)
    return f"{x.mean():.2f} [{lo:.2f}, {hi:.2f}] | {np.median(x):.2f} | {100 * share_below(x, 5):.0f}% | " \
           f"{100 * share_above(x, 15):.0f}%"


def compare(a: list[Path], b: list[Path], labels: tuple[str, str], method: str, other: str | None) -> str:
    ra, rb = read_side(a, method), read_side(b, other or method)
    lines = [f"| variant | pairs | {labels[0]}: mean [95%] | median | < 5 | > 15 | {labels[1]}: mean [95%] | "
             f"median | < 5 | > 15 | {labels[1]} - {labels[0]} [95%] |", "|" + "---|" * 11]
    for v in sorted({k[0] for k in ra} & {k[0] for k in rb}):
        keys = sorted(k for k in ra if k[0] == v and k in rb)
        xa, xb = np.array([ra[k] for k in keys]), np.array([rb[k] for k in keys])
        d, lo, hi = paired_difference(xb, xa)
        lines.append(f"| {v} | {len(keys)} | {_cell(xa)} | {_cell(xb)} | {d:+.2f} [{lo:+.2f}, {hi:+.2f}] |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="results.csv, or several comma-separated (their per-pair mean)")
    p.add_argument("b", help="results.csv, or several comma-separated (their per-pair mean)")
    p.add_argument("--labels", default="A,B")
    p.add_argument("--method", default="ifmatch")
    p.add_argument("--other-method", default=None)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    labels = tuple(s.strip() for s in args.labels.split(","))
    if len(labels) != 2:
        print("compare_runs: error: --labels needs two names", file=sys.stderr)
        return 2
    sides = [[Path(x.strip()) for x in side.split(",") if x.strip()] for side in (args.a, args.b)]
    for f in (f for side in sides for f in side):
        if not f.is_file():
            print(f"compare_runs: error: {f} is not a file", file=sys.stderr)
            return 2
    if not all(sides):
        print("compare_runs: error: each side needs at least one results.csv", file=sys.stderr)
        return 2
    text = compare(sides[0], sides[1], labels, args.method, args.other_method)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
