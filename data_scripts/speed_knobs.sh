#!/usr/bin/env bash
# The README's speed-knob rows (issue 14): the inference bench under each setting, interleaved twice in one run,
# and the held-out error of each setting on the open-world bodies (orientation given, shipped model): the 12
# validation bodies (24 pairs, where a setting is chosen) and the 24 test bodies (48 pairs).
# Needs data_scripts/open_world_benchmark.sh's data (data/open_world, data/open_world_canonical) and its
# $OUT/{val,test}_canonical_shipped runs for the paired differences.
#   bash data_scripts/speed_knobs.sh [OUT=results/open_world] [KNOB ...]
# A KNOB is one quoted setting, e.g. "infer.stage1_steps=40 infer.n_points=500"; without any, the README's rows.
# "infer.seed=1" is the default under other random draws: the noise floor of a paired difference.
set -euo pipefail
OUT=${1:-results/open_world}
shift || true
OW=data/open_world
if [ $# -gt 0 ]; then
  KNOBS=("$@")
else
  KNOBS=("infer.race_steps=25" "infer.stage2_target_points=2500" "infer.race_steps=25 infer.stage2_target_points=2500"
         "infer.n_restarts=1" "infer.seed=1" "infer.n_points=500" "infer.n_points=500 infer.stage2_target_points=2500"
         "infer.stage1_steps=40" "infer.stage1_steps=40 infer.n_points=500"
         "infer.stage1_steps=40 infer.n_points=500 infer.stage2_target_points=2500"  # = --fast
         "infer.stage2_lr=2e-3" "infer.stage1_steps=40 infer.stage2_lr=2e-3 infer.stage2_steps=150"
         "infer.stage2_steps=500"
         "infer.stage1_steps=40 infer.n_points=500 infer.stage2_target_points=2500 infer.stage2_steps=500")
fi
for rep in 1 2; do
  for cfg in default "${KNOBS[@]}"; do
    SETS=(); [ "$cfg" != default ] && for s in $cfg; do SETS+=(--set "$s"); done
    echo "== $cfg (repeat $rep)"
    python -m ifmatch.bench infer --geodesic-sources 5 "${SETS[@]}" | tail -n 1
  done
done
for cfg in "${KNOBS[@]}"; do
  SETS=(); for s in $cfg; do SETS+=(--set "$s"); done
  NAME=$(echo "$cfg" | sed 's/ /_/g; s/=/-/g; s/\./_/g')
  for split in val test; do
    P=48; [ $split = val ] && P=24
    SUFFIX=""; [ $split = val ] && SUFFIX="_val"  # the test runs keep the folder names of the first rows
    ifmatch evaluate --benchmark data/open_world_canonical/$split --clean $OW/$split/clean --pairs $P \
      --eval-points 1000 --variants remeshed --methods ifmatch --canonical "${SETS[@]}" \
      --out $OUT/speed_$NAME$SUFFIX --no-progress
    python data_scripts/compare_runs.py $OUT/${split}_canonical_shipped/results.csv \
      $OUT/speed_$NAME$SUFFIX/results.csv --labels default,"$cfg" --out $OUT/speed_${NAME}${SUFFIX}_vs_default.md
  done
done
