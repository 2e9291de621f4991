"""Two training runs' loss curves side by side: each term's mean over windows of steps, and their ratio.

For a change that should not change what training computes in expectation (e.g. ``loss.jacobian_points``, a
subset estimate of L_smooth / L_vol) but changes its cost: run both from the same seed and data, then

    python data_scripts/compare_training_logs.py RUN_A/log.jsonl RUN_B/log.jsonl --labels full,subset --window 100

Prints a Markdown table (one row per window and term: mean of A, mean of B, B / A) and the last line as JSON.
Every logged row is one step's terms (``train.log_every``); a window's mean is over the rows in it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

TERMS = ("total", "surf", "sdr", "sdf_value", "sdf_eikonal", "smooth", "vol")


def read_log(path: Path) -> list[dict]:
    rows = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill
        if "step" in r and "total" in r:
            rows.append(r)
    return rows


def windows(rows: list[dict], terms: tuple[str, ...], window: int) -> dict[int, dict[str, float]]:
    """``{window end step: {term: mean}}`` over the rows with ``end - window < step <= end``."""
    out: dict[int, dict[str, float]] = {}
    last = max((r["step"] for r in rows), default=0)
    for end in range(window, last + 1, window):
        sel = [r for r in rows if end - window < r["step"] <= end]
        if sel:
            out[end] = {t: float(np.mean([r[t] for r in sel if t in r])) for t in terms}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--labels", default="a,b")
    ap.add_argument("--window", type=int, default=100, help="steps per window (default 100)")
    ap.add_argument("--terms", default=",".join(TERMS))
    args = ap.parse_args(argv)
    labels = [s.strip() for s in args.labels.split(",")]
    if len(labels) != 2 or not all(labels):
        print("compare_training_logs: --labels needs two names, e.g. --labels base,fast", file=sys.stderr)
        return 2
    la, lb = labels
    terms = tuple(t for t in args.terms.split(",") if t)
    if args.window < 1:
        print("compare_training_logs: --window must be >= 1", file=sys.stderr)
        return 2
    for p in (args.a, args.b):
        if not p.is_file():
            print(f"compare_training_logs: {p}: no such file", file=sys.stderr)
            return 2
    wa, wb = (windows(read_log(p), terms, args.window) for p in (args.a, args.b))
    common = sorted(set(wa) & set(wb))
    if not common:
        print("compare_training_logs: the two logs share no complete window", file=sys.stderr)
        return 2
    print(f"| steps | term | {la} | {lb} | {lb} / {la} |")
    print("|---|---|---|---|---|")
    ratios: dict[str, list[float]] = {t: [] for t in terms}
    for end in common:
        for t in terms:
            a, b = wa[end][t], wb[end][t]
            r = b / a if a else float("nan")
            ratios[t].append(r)
            print(f"| {end - args.window + 1}-{end} | {t} | {a:.4g} | {b:.4g} | {r:.3f} |")
    summary = {"windows": len(common), "last_window": common[-1],
               "last_ratio": {t: ratios[t][-1] for t in terms},
               "mean_ratio": {t: float(np.nanmean(ratios[t])) for t in terms}}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
