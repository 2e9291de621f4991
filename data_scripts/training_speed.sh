#!/usr/bin/env bash
# The README's training-step rows (issue 14): the training bench under each setting, interleaved twice in one
# run; 400-step loss curves of each setting from the same seed and data; and the shipped model's whole training
# (cpu preset, upstream loss weights, 3,780 steps) retrained with and without the cheaper step, each scored on the
# open-world bodies with the orientation given (needs data_scripts/open_world_benchmark.sh's data and runs).
#   bash data_scripts/training_speed.sh [OUT=results/training_speed] [DATA=data/humans_cpu]
set -euo pipefail
OUT=${1:-results/training_speed}
DATA=${2:-data/humans_cpu}
OW=data/open_world
mkdir -p $OUT
KNOBS=("loss.jacobian_points=125" "loss.jacobian_points=125 data.n_sdr=500")
for rep in 1 2; do
  for cfg in default "${KNOBS[@]}"; do
    SETS=(); [ "$cfg" != default ] && for s in $cfg; do SETS+=(--set "$s"); done
    echo "== $cfg (repeat $rep)"
    python -m ifmatch.bench train --preset cpu --threads 1 --steps 12 "${SETS[@]}" | tail -n 1
  done
done > $OUT/bench.log
for cfg in default "${KNOBS[@]}"; do
  SETS=(); [ "$cfg" != default ] && for s in $cfg; do SETS+=(--set "$s"); done
  NAME=$(echo "$cfg" | sed 's/ /_/g; s/=/-/g; s/\./_/g')
  ifmatch train --preset cpu --data $DATA --out $OUT/curve_$NAME --overwrite --set train.max_steps=400 \
    --set train.log_every=10 --set train.checkpoint_every=400 "${SETS[@]}" --no-progress
  [ "$cfg" = default ] || python data_scripts/compare_training_logs.py $OUT/curve_default/log.jsonl \
    $OUT/curve_$NAME/log.jsonl --labels default,"$cfg" --window 100 > $OUT/curve_${NAME}_vs_default.md
done
# the whole training (base), with the cheaper steps (fast, jp125), under another training seed (base_s1: how far
# two trainings of one recipe land apart) and with the Jacobian subset's saved time spent on more steps
# (jp125_5400: 5,400 steps at 0.70x the step = the base's 3,780 steps' CPU time), the subset under the second
# seed too (jp125_s1: two seeds per arm, compared seed-averaged), then each model on the open-world bodies
FAST=(--set loss.jacobian_points=125 --set data.n_sdr=500)
for M in base fast jp125 base_s1 jp125_5400 jp125_s1; do
  case $M in
    base) SETS=() ;;
    fast) SETS=("${FAST[@]}") ;;
    jp125) SETS=(--set loss.jacobian_points=125) ;;
    base_s1) SETS=(--set train.seed=1) ;;
    jp125_5400) SETS=(--set loss.jacobian_points=125 --set train.max_steps=5400) ;;
    jp125_s1) SETS=(--set loss.jacobian_points=125 --set train.seed=1) ;;
  esac
  R=(); [ -f $OUT/train_$M/last.pt ] && R=(--resume)
  ifmatch train --preset cpu --data $DATA --out $OUT/train_$M --loss-weights upstream --set train.max_minutes=none \
    "${SETS[@]}" "${R[@]}" --no-progress
  for split in val test; do
    P=48; [ $split = val ] && P=24
    ifmatch evaluate --benchmark data/open_world_canonical/$split --clean $OW/$split/clean --pairs $P \
      --eval-points 1000 --variants remeshed --methods ifmatch --canonical --checkpoint $OUT/train_$M/last.pt \
      --out $OUT/${split}_canonical_$M --no-progress
  done
done
python data_scripts/compare_training_logs.py $OUT/train_base/log.jsonl $OUT/train_fast/log.jsonl \
  --labels base,fast --window 500 > $OUT/train_fast_vs_base.md
python data_scripts/compare_training_logs.py $OUT/train_base/log.jsonl $OUT/train_jp125/log.jsonl \
  --labels base,jacobian_points=125 --window 500 > $OUT/train_jp125_vs_base.md
python data_scripts/compare_training_logs.py $OUT/train_base/log.jsonl $OUT/train_base_s1/log.jsonl \
  --labels base,seed-1 --window 500 > $OUT/train_base_s1_vs_base.md
for split in val test; do
  for M in fast jp125 base_s1 jp125_5400 jp125_s1; do
    python data_scripts/compare_runs.py $OUT/${split}_canonical_base/results.csv $OUT/${split}_canonical_$M/results.csv \
      --labels base,$M --out $OUT/${split}_canonical_${M}_vs_base.md
  done
done
python data_scripts/compare_training_logs.py $OUT/train_jp125/log.jsonl $OUT/train_jp125_s1/log.jsonl \
  --labels jacobian_points=125,jacobian_points=125+seed-1 --window 500 > $OUT/train_jp125_s1_vs_jp125.md
# two seeds per arm: the Jacobian subset against the base, each side the per-pair mean over its two trainings
for split in val test; do
  python data_scripts/compare_runs.py $OUT/${split}_canonical_base/results.csv,$OUT/${split}_canonical_base_s1/results.csv \
    $OUT/${split}_canonical_jp125/results.csv,$OUT/${split}_canonical_jp125_s1/results.csv \
    --labels "base (seeds 0+1),jacobian_points=125 (seeds 0+1)" --out $OUT/${split}_canonical_jp125_2seeds_vs_base_2seeds.md
done
