#!/usr/bin/env python
"""Spread over training seeds: the same method's mean geodesic error x 100 per variant from several
``ifmatch evaluate`` runs of the same benchmark (one run per training seed).

    python data_scripts/seed_spread.py results/bench4_ifmatch/results.json results/bench4_seed1/results.json \
        --labels "seed 0,seed 1" --out results/seed_spread.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def spread_table(results: list[dict], labels: list[str], method: str = "ifmatch") -> str:
    """Markdown table: one column per run, then mean and max - min over runs; last row: mean over variants."""
    if len(results) != len(labels) or len(results) < 2:
        raise SystemExit("need at least two results.json files and one label per file")
    variants = [v for v in results[0]["summary"] if all(v in r["summary"] for r in results)]
    rows, cols = [], []
    for v in variants:
        errs = []
        for r in results:
            e = r["summary"][v].get(method)
            if e is None or e.get("status") != "ok":
                raise SystemExit(f"{v}: method {method!r} has no result in one of the runs")
            errs.append(float(e["mean_error_x100"]))
        cols.append(errs)
        rows.append(f"| {v} | " + " | ".join(f"{x:.2f}" for x in errs)
                    + f" | {np.mean(errs):.2f} | {np.ptp(errs):.2f} |")
    per_run = np.asarray(cols).mean(axis=0)
    rows.append("| **mean over variants** | " + " | ".join(f"{x:.2f}" for x in per_run)
                + f" | {per_run.mean():.2f} | {np.ptp(per_run):.2f} |")
    head = ["| variant | " + " | ".join(labels) + " | mean | max - min |", "|---|" + "---|" * (len(labels) + 2)]
    return "\n".join(head + rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="results.json of each run")
    ap.add_argument("--labels", required=True, help="comma-separated, one per file")
    ap.add_argument("--method", default="ifmatch")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    text = spread_table([json.loads(p.read_text()) for p in a.results], a.labels.split(","), a.method)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
