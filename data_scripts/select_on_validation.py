#!/usr/bin/env python
"""Choose inference hyper-parameters of the shipped model on a **validation** split, never on the test bodies.

The validation bodies are the held-out split of an independent anny stream (``--seed 101``; the training and
test bodies of data/humans_cpu come from seed 0's streams, see ``ifmatch.data.humans``). Each candidate setting is
scored on the same corrupted copies of them; the table says which is best per variant and on average.

    python data_scripts/select_on_validation.py            # makes data/val4 and data/valbench4 if missing

Candidates, by default (the question the README's clutter row raised): the paper's plain Chamfer refinement
(Eq. 10) vs a trimmed Chamfer dropping the 10% / 20% largest input->template distances. With ``--checkpoints``
the candidates are trained models instead (e.g. the paper's vs the public code's loss weights, two seeds each),
scored on the variants of ``--variants``:

    python data_scripts/select_on_validation.py --bench data/valbench4_models --out results/validation_models \
        --variants remeshed,noisy_cloud,missing_parts,outliers_noise,clutter \
        --checkpoints "paper s0=runs/cpu_seed0/last.pt,paper s1=runs/cpu_seed1/last.pt,..."
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

CANDIDATES = {
    "plain Chamfer (paper)": [],
    "trim 0.1": ["infer.chamfer_trim=0.1"],
    "trim 0.2": ["infer.chamfer_trim=0.2"],
}
VARIANTS = ["noisy_cloud", "clutter", "clutter_20"]


def main(argv=None) -> int:
    from ifmatch.data import corrupt, humans
    from ifmatch.eval.benchmark import evaluate_benchmark
    from ifmatch.data.io import atomic_write_bytes
    from ifmatch.checkpoint import default_checkpoint
    from ifmatch.match import Matcher

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--val", type=Path, default=Path("data/val4"), help="validation humans folder (made if missing)")
    ap.add_argument("--bench", type=Path, default=Path("data/valbench4"), help="its benchmark (made if missing)")
    ap.add_argument("--out", type=Path, default=Path("results/validation"))
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--n-bodies", type=int, default=4)
    ap.add_argument("--seed", type=int, default=101, help="validation stream seed (not the training seed 0)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated corruption variants")
    ap.add_argument("--checkpoints", default="",
                    help="compare models instead of Chamfer settings: comma-separated LABEL=PATH")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    if args.checkpoints:
        pairs = [item.split("=", 1) for item in args.checkpoints.split(",") if item]
        if any(len(p) != 2 or not p[0] or not p[1] for p in pairs):
            raise SystemExit("--checkpoints: expected LABEL=PATH[,LABEL=PATH...]")
        candidates = {label.strip(): (Path(path), []) for label, path in pairs}
    else:
        ck = args.checkpoint or default_checkpoint()
        candidates = {name: (ck, ov) for name, ov in CANDIDATES.items()}

    t0 = time.perf_counter()
    if not (args.val / "split.json").is_file():
        humans.make_humans(args.val, 1, args.n_bodies, seed=args.seed, topology="notoes_collapse10pc",
                           progress=False)
    if not (args.bench / "variants.json").is_file():
        corrupt.make_variants(args.val, args.bench, args.seed, variants=variants)
    methods = {name: Matcher(ck, overrides=ov, cache_dir=args.out / "fits" / name.split(" (")[0].replace(" ", "_"))
               for name, (ck, ov) in candidates.items()}
    res = evaluate_benchmark(args.bench, methods, args.out, clean_dir=args.val, seed=args.seed, progress=False,
                             variants=variants, keypoints="none",
                             notes=[f"validation split: test split of `ifmatch data humans --seed {args.seed}`, "
                                    "independent of the training and test bodies (seed 0)"])
    table = {v: {m: res.summary[v][m]["mean_error_x100"] for m in methods} for v in variants}
    mean = {m: sum(table[v][m] for v in variants) / len(variants) for m in methods}
    choice = {v: min(table[v], key=table[v].get) for v in variants}
    lines = ["| candidate | " + " | ".join(variants) + " | mean |", "|---|" + "---|" * (len(variants) + 1)]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(f"{table[v][m]:.2f}" for v in variants) + f" | {mean[m]:.2f} |")
    lines += ["", "best per variant: " + ", ".join(f"{v}: {c}" for v, c in choice.items()),
              f"best on average: {min(mean, key=mean.get)}", f"{time.perf_counter() - t0:.0f} s"]
    text = "\n".join(lines)
    atomic_write_bytes(args.out / "selection.md", (text + "\n").encode())
    atomic_write_bytes(args.out / "selection.json", json.dumps(
        {"seed": args.seed,
         "candidates": {k: {"checkpoint": str(c), "overrides": o} for k, (c, o) in candidates.items()},
         "errors": table, "mean": mean, "best_per_variant": choice}, indent=1).encode())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
