#!/usr/bin/env bash
# The supplementary's ablation table at cpu-preset scale (README "Results: ablations").
# Usage: bash data_scripts/ablations_cpu.sh [ablation ...]   (default: every ablation, in table order)
# Each ablation is trained (cpu preset, seed 0, no wall-time cap so every row sees the same 3,780 steps) and
# evaluated on data/bench4 (re-meshed, noisy cloud) on its own, so the script can be split over cores and
# stopped at any time: finished trainings and fits are reused, a killed training resumes. The "ours" and
# "w/o field regularisers" rows reuse the shipped model's and the surface-only baseline's runs when their
# checkpoints are copied in first (same config; see README). A last call writes the table of all the rows asked
# for into results/ablations_cpu/ablations.md (nothing is trained or fitted again then).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
OUT=results/ablations_cpu
COMMON=(--preset cpu --data data/humans_cpu --bench data/bench4 --out "$OUT" --seed 0 --set train.max_minutes=none)
NAMES=("$@")
if [ ${#NAMES[@]} -eq 0 ]; then
    NAMES=(ours te_wo_sdr wo_chamfer test_time_dropout wo_field_reg wo_sdfnet tr_te_wo_sdr wo_surf
           sdr_kernel_linear volume_displacement def_activation_sine loss_upstream)
fi
failed=()
for n in "${NAMES[@]}"; do
    echo "=== $n $(date -Is)"
    ifmatch experiments ablations "${COMMON[@]}" --names "$n" --no-progress || failed+=("$n")
done
if [ ${#failed[@]} -gt 0 ]; then
    echo "failed: ${failed[*]} (rerun them; finished trainings are reused)" >&2
    exit 1
fi
# the whole table in one call: every training is reused and every fit read from its cache
echo "=== table $(date -Is)"
ifmatch experiments ablations "${COMMON[@]}" --names "$(IFS=,; echo "${NAMES[*]}")" --no-progress
