#!/usr/bin/env bash
# The README's speed-knob rows (issue 14): the inference bench under each setting, interleaved twice in one run,
# and the held-out error of each setting on the open-world test bodies (orientation given, shipped model).
# Needs data_scripts/open_world_benchmark.sh's data (data/open_world, data/open_world_canonical) and its
# $OUT/test_canonical_shipped run for the paired differences.
#   bash data_scripts/speed_knobs.sh [OUT=results/open_world]
set -euo pipefail
OUT=${1:-results/open_world}
OW=data/open_world
KNOBS=("infer.race_steps=25" "infer.stage2_target_points=2500" "infer.race_steps=25 infer.stage2_target_points=2500"
       "infer.n_restarts=1")
for rep in 1 2; do
  for cfg in default "${KNOBS[@]}"; do
    SETS=(); [ "$cfg" != default ] && for s in $cfg; do SETS+=(--set "$s"); done
    echo "== $cfg (repeat $rep)"
    python -m ifmatch.bench infer --geodesic-sources 5 "${SETS[@]}" | tail -n 1
  done
done
for cfg in "${KNOBS[@]}"; do
  SETS=(); for s in $cfg; do SETS+=(--set "$s"); done
  NAME=$(echo "$cfg" | tr ' =.' '_--')
  ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants remeshed --methods ifmatch --canonical "${SETS[@]}" --out $OUT/speed_$NAME --no-progress
  python data_scripts/compare_runs.py $OUT/test_canonical_shipped/results.csv $OUT/speed_$NAME/results.csv \
    --labels default,"$cfg" --out $OUT/speed_${NAME}_vs_default.md
done
