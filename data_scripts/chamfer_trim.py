#!/usr/bin/env python
"""Plain Chamfer refinement (Eq. 10, the paper's) vs a trimmed one (infer.chamfer_trim=0.2: the 20% largest
input->template distances are dropped) on the clutter variants, shipped model, data/bench4, seed 0."""

from pathlib import Path

from ifmatch.evaluate import evaluate_benchmark
from ifmatch.match import Matcher

if __name__ == "__main__":
    ck = Path("ifmatch/assets/model_cpu.pt")
    methods = {"trim_0": Matcher(ck), "trim_0.2": Matcher(ck, overrides=["infer.chamfer_trim=0.2"])}
    evaluate_benchmark("data/bench4", methods, "results/trim", variants=["clutter", "clutter_20"], seed=0,
                       progress=False)
    print(Path("results/trim/table.md").read_text())
