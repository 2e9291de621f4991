#!/usr/bin/env python
"""The ablations that need no new training, at cpu-preset scale, with the shipped model.

Rows of the supplementary's Table 1 that share the full model's training are test-time switches of the shipped
checkpoint: "Te w/o SDR" (infer.use_sdr=false) and "w/o Opt" (no Chamfer refinement, infer.stage2_steps=0).
"w/o field regularisers" is the surface-only model of data_scripts/reproduce_cpu.sh (trained with loss.sdr=0,
loss.smooth=0, loss.vol=0), fitted without SDR at test time as the supplementary says. The other rows need new
trainings (`ifmatch experiments ablations --preset cpu`).
"""

import argparse
from pathlib import Path

from ifmatch.eval.benchmark import evaluate_benchmark
from ifmatch.match import Matcher


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--benchmark", type=Path, default=Path("data/bench4"))
    ap.add_argument("--checkpoint", type=Path, default=Path("ifmatch/assets/model_cpu.pt"))
    ap.add_argument("--surface-only", type=Path, default=Path("runs/cpu_surface_only_seed0/last.pt"))
    ap.add_argument("--variants", default="remeshed,noisy_cloud")
    ap.add_argument("--out", type=Path, default=Path("results/ablations_shipped"))
    a = ap.parse_args()
    methods = {
        "ours": Matcher(a.checkpoint),
        "te_wo_sdr": Matcher(a.checkpoint, overrides=["infer.use_sdr=false"]),
        "wo_chamfer": Matcher(a.checkpoint, overrides=["infer.stage2_steps=0"]),
        "wo_field_regul": Matcher(a.surface_only, overrides=["infer.use_sdr=false"]),
    }
    evaluate_benchmark(a.benchmark, methods, a.out, variants=a.variants.split(","), seed=0,
                       notes=["ablations at cpu scale that need no new training; see data_scripts/ablations_shipped.py"])
    print((a.out / "table.md").read_text())


if __name__ == "__main__":
    main()
