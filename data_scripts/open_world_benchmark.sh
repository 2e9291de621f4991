#!/usr/bin/env bash
# The README's open-world tables, end to end (seed 0). Hours on a 2-core CPU: every step resumes when rerun.
#   bash data_scripts/open_world_benchmark.sh [OUT=results/open_world]
set -euo pipefail
OUT=${1:-results/open_world}
OW=data/open_world
SHIPPED=ifmatch/assets/model_cpu.pt
WIDE=ifmatch/assets/model_wide.pt
EV="--pairs 48 --eval-points 1000 --variants remeshed --no-progress"
# the facing rule the tables of the orientation search were measured with before "auto" became the default
CH="--set infer.orient_facing_rule=chamfer"
# the facing check's frames every run above the last section was measured with (the turned frame only), before
# "survivors" (the search's other round-2 survivors as well) became the default
TU="--set infer.orient_facing_candidates=turned"
# an evaluate command in two processes: each fits half of the shapes (--fit-shard), then one run scores the pairs
sharded() { "$@" --fit-shard 1/2 & local a=$!; "$@" --fit-shard 2/2 & local b=$!; wait $a; wait $b; "$@"; }
# a run's orientation table (data_scripts/orientation_decisions.py): decisions RUN TRANSFORMS_JSON
decisions() { python data_scripts/orientation_decisions.py $OUT/$1 --transforms $2 > $OUT/$1/orientation.md; }
# 24 test + 12 validation bodies, held out by construction, each file under its own facing/up axis/unit/offset
[ -f $OW/open_world.json ] || ifmatch data open-world --out $OW --n-bodies 24 --n-val 12 --seed 0
# the same files with their transforms undone: poses and shapes alone, apart from the orientation decision
[ -f data/open_world_canonical/val/variants.json ] || \
  python data_scripts/canonical_frame_benchmark.py $OW/val/bench data/open_world_canonical/val
[ -f data/open_world_canonical/test/variants.json ] || \
  python data_scripts/canonical_frame_benchmark.py $OW/test/bench data/open_world_canonical/test
# model selection on the validation bodies only (rule fixed before: the lower mean on re-meshed)
for M in shipped wide; do
  CK=$SHIPPED; [ $M = wide ] && CK=$WIDE
  ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
    --variants remeshed --methods ifmatch,euclidean --checkpoint $CK --canonical --out $OUT/val_canonical_$M --no-progress
done
python data_scripts/compare_runs.py $OUT/val_canonical_shipped/results.csv $OUT/val_canonical_wide/results.csv \
  --labels shipped,wide --out $OUT/val_canonical_shipped_vs_wide.md
# test: canonical frame, both models; baselines on the files as written (ZoomOut is intrinsic)
for M in shipped wide; do
  CK=$SHIPPED; [ $M = wide ] && CK=$WIDE
  ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean $EV --methods ifmatch,euclidean \
    --checkpoint $CK --canonical --out $OUT/test_canonical_$M
done
ifmatch evaluate --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods euclidean,zoomout --out $OUT/test_baselines
# the corrupted variants: shipped model, orientation given; Euclidean NN on the files as written
for V in noisy_cloud partial outliers_noise clutter; do
  ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants $V --methods ifmatch,euclidean --canonical --out $OUT/test_canonical_shipped_corrupted/$V --no-progress
done
ifmatch evaluate --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 --methods euclidean \
  --out $OUT/test_baselines_all_variants --no-progress
# the trimmed Chamfer (infer.chamfer_trim=0.1: the farthest 10% of input -> template distances left out of Eq. 10)
for V in clutter outliers_noise remeshed; do
  ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants $V --methods ifmatch,euclidean --canonical --set infer.chamfer_trim=0.1 \
    --out $OUT/test_canonical_shipped_corrupted/${V}_trim0.1 --no-progress
done
python data_scripts/compare_runs.py $OUT/test_canonical_shipped/results.csv $OUT/test_canonical_wide/results.csv \
  --labels shipped,wide --out $OUT/test_canonical_shipped_vs_wide.md
for M in shipped wide; do
  python data_scripts/compare_runs.py $OUT/test_baselines/results.csv $OUT/test_canonical_$M/results.csv \
    --labels zoomout,$M --method zoomout --other-method ifmatch --out $OUT/test_canonical_${M}_vs_zoomout.md
done
# the default pipeline on the files as written: orientation search and facing check on (two shares of the fits
# side by side, then the scoring run); and without the facing check (the search alone), for the paired difference
sharded ifmatch evaluate $TU $CH --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch,euclidean --checkpoint $WIDE --out $OUT/val_search_wide --no-progress
sharded ifmatch evaluate $TU $CH --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean,zoomout \
  --out $OUT/test_default_shipped
sharded ifmatch evaluate $TU $CH --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean,zoomout \
  --checkpoint $WIDE --out $OUT/test_search_wide
python data_scripts/compare_runs.py $OUT/test_default_shipped/results.csv $OUT/test_search_wide/results.csv \
  --labels shipped,wide --out $OUT/test_default_shipped_vs_wide.md
# the default pipeline on the noisy clouds (model_wide.pt): validation (fits only: the facing check's decisions) and test
sharded ifmatch evaluate $TU $CH --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants noisy_cloud --methods ifmatch,euclidean --checkpoint $WIDE --out $OUT/val_default_wide_noisy_cloud --no-progress
sharded ifmatch evaluate $TU $CH --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 \
  --variants noisy_cloud --methods ifmatch,euclidean --checkpoint $WIDE --out $OUT/test_default_wide_noisy_cloud --no-progress
for V in noisy_cloud partial outliers_noise clutter; do
  sharded ifmatch evaluate $TU $CH --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants $V --methods ifmatch,euclidean --out $OUT/test_default_shipped_$V --no-progress
  python data_scripts/compare_runs.py $OUT/test_canonical_shipped_corrupted/$V/results.csv \
    $OUT/test_default_shipped_$V/results.csv --labels given,default --out $OUT/test_default_shipped_${V}_vs_given.md
done
sharded ifmatch evaluate $TU $CH --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean,zoomout \
  --checkpoint $WIDE --set infer.orient_facing_check=false --out $OUT/test_search_wide_nocheck
python data_scripts/compare_runs.py $OUT/test_search_wide_nocheck/results.csv $OUT/test_search_wide/results.csv \
  --labels search,search+facing --out $OUT/test_search_wide_nocheck_vs_facing.md
# the facing check's rule, chosen on the validation bodies (the default pipeline, shipped model: both facings'
# figures are in the rows, so orientation_decisions.py replays each rule), then the chosen one on test
sharded ifmatch evaluate $TU $CH --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch,euclidean --out $OUT/val_default_shipped --no-progress
sharded ifmatch evaluate $TU --set infer.orient_facing_rule=unexplained --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants noisy_cloud --methods ifmatch,euclidean --out $OUT/val_default_shipped_noisy_cloud --no-progress
sharded ifmatch evaluate $TU --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean \
  --set infer.orient_facing_rule=unexplained --out $OUT/test_default_shipped_rule_unexplained
for V in partial noisy_cloud; do
  sharded ifmatch evaluate $TU --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants $V --methods ifmatch,euclidean --set infer.orient_facing_rule=unexplained \
    --out $OUT/test_default_shipped_unexpl_$V --no-progress
  python data_scripts/compare_runs.py $OUT/test_default_shipped_$V/results.csv \
    $OUT/test_default_shipped_unexpl_$V/results.csv --labels chamfer,unexplained \
    --out $OUT/test_default_shipped_${V}_facing_rules.md
done
python data_scripts/compare_runs.py $OUT/test_default_shipped/results.csv \
  $OUT/test_default_shipped_rule_unexplained/results.csv --labels chamfer,unexplained \
  --out $OUT/test_default_shipped_facing_rules.md
python data_scripts/compare_runs.py $OUT/test_baselines/results.csv \
  $OUT/test_default_shipped_rule_unexplained/results.csv --labels zoomout,default --method zoomout \
  --other-method ifmatch --out $OUT/test_default_shipped_rule_unexplained_vs_zoomout.md
# the closed-world table at 20 bodies (the classic family's 20 test bodies, re-meshed; canonical frame)
[ -f data/humans_cpu/split.json ] || ifmatch data humans --out data/humans_cpu --n-train 500 --n-test 20 --seed 0 \
  --topology notoes_collapse10pc --family classic
[ -f data/bench20/variants.json ] || ifmatch data variants --data data/humans_cpu --out data/bench20 --seed 0
for M in shipped wide; do
  CK=$SHIPPED; [ $M = wide ] && CK=$WIDE
  ifmatch evaluate --benchmark data/bench20 --clean data/humans_cpu --variants remeshed --methods ifmatch,euclidean \
    --checkpoint $CK --canonical --out $OUT/closed20_$M --no-progress
done
python data_scripts/compare_runs.py $OUT/closed20_shipped/results.csv $OUT/closed20_wide/results.csv \
  --labels shipped,wide --out $OUT/closed20_shipped_vs_wide.md
# the other variants of the same 20 bodies (shipped model)
ifmatch evaluate --benchmark data/bench20 --clean data/humans_cpu --variants noisy_cloud,missing_parts,outliers_noise,clutter \
  --methods ifmatch,euclidean --canonical --out $OUT/closed20_shipped_variants --no-progress
# how right the orientation decisions were, per shape (the README's counts)
for R in test_search_wide test_default_shipped test_default_wide_noisy_cloud test_default_shipped_noisy_cloud \
    test_default_shipped_partial test_default_shipped_outliers_noise test_default_shipped_clutter \
    test_default_shipped_rule_unexplained test_default_shipped_unexpl_partial test_default_shipped_unexpl_noisy_cloud; do
  decisions $R $OW/test/bench/transforms.json
done
# the default pipeline with 500 stage-2 steps (chosen on the validation bodies with the orientation given:
# data_scripts/speed_knobs.sh), on both splits
sharded ifmatch evaluate $TU --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch,euclidean --set infer.stage2_steps=500 --out $OUT/val_default_shipped_s2x500 --no-progress
sharded ifmatch evaluate $TU --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean \
  --set infer.stage2_steps=500 --out $OUT/test_default_shipped_s2x500
python data_scripts/compare_runs.py $OUT/test_default_shipped_rule_unexplained/results.csv \
  $OUT/test_default_shipped_s2x500/results.csv --labels default,stage2_steps=500 --out $OUT/test_default_shipped_s2x500_vs_default.md
python data_scripts/compare_runs.py $OUT/val_default_shipped/results.csv $OUT/val_default_shipped_s2x500/results.csv \
  --labels "default (Chamfer rule),auto rule + stage2_steps=500" --out $OUT/val_default_shipped_s2x500_vs_chamfer_rule.md
python data_scripts/orientation_decisions.py $OUT/test_default_shipped_s2x500 --transforms $OW/test/bench/transforms.json \
  --given $OUT/test_canonical_shipped > $OUT/test_default_shipped_s2x500/orientation_cost.md
decisions val_default_shipped_s2x500 $OW/val/bench/transforms.json
# what the decisions cost: the default pipeline's pairs by their worse decision, against the orientation given
python data_scripts/orientation_decisions.py $OUT/test_default_shipped_rule_unexplained \
  --transforms $OW/test/bench/transforms.json --given $OUT/test_canonical_shipped \
  > $OUT/test_default_shipped_rule_unexplained/orientation_cost.md
for R in val_search_wide val_default_wide_noisy_cloud val_default_shipped val_default_shipped_noisy_cloud; do
  decisions $R $OW/val/bench/transforms.json
done
# the field refinement (infer.refine_steps; not in the paper): its weight chosen on the first 6 validation pairs
# (orientation given), then all 24 validation pairs, the 48 test pairs, and the default pipeline on the test files
awk -F, 'NR > 1 && NR <= 7 {print $4, $5}' $OUT/val_canonical_shipped/results.csv > $OUT/val_first6_pairs.txt
for W in 1e-2 1e-3 1e-4; do
  LR=1e-4; [ $W = 1e-2 ] && LR=3e-4
  ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs $OUT/val_first6_pairs.txt \
    --eval-points 1000 --variants remeshed --methods ifmatch --canonical --set infer.refine_steps=100 \
    --set infer.refine_lr=$LR --set infer.refine_weight=$W --out $OUT/val6_refine_w$W --no-progress
done
ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch --canonical --set infer.refine_steps=100 --out $OUT/val_canonical_refine100 --no-progress
ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch --canonical --set infer.refine_steps=200 --out $OUT/val_canonical_refine200 --no-progress
ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean $EV --methods ifmatch --canonical \
  --set infer.refine_steps=100 --out $OUT/test_canonical_refine100
sharded ifmatch evaluate $TU --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean \
  --set infer.refine_steps=100 --out $OUT/test_default_shipped_refine100
for W in 1e-2 1e-3 1e-4; do
  python data_scripts/compare_runs.py $OUT/val_canonical_shipped/results.csv $OUT/val6_refine_w$W/results.csv \
    --labels default,refine_weight=$W --out $OUT/val6_refine_w${W}_vs_default.md
done
for S in val test; do
  python data_scripts/compare_runs.py $OUT/${S}_canonical_shipped/results.csv $OUT/${S}_canonical_refine100/results.csv \
    --labels default,refine_steps=100 --out $OUT/${S}_canonical_refine100_vs_default.md
done
# ... on the validation bodies' one-sided scans, noisy clouds and clutter (orientation given), with and without it
for V in partial noisy_cloud clutter; do
  for R in 0 100; do
    ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
      --variants $V --methods ifmatch --canonical --set infer.refine_steps=$R --out $OUT/val_canonical_${V}_refine$R --no-progress
  done
  python data_scripts/compare_runs.py $OUT/val_canonical_${V}_refine0/results.csv $OUT/val_canonical_${V}_refine100/results.csv \
    --labels default,refine_steps=100 --out $OUT/val_canonical_${V}_refine100_vs_default.md
done
# ... on the test bodies' noisy clouds and one-sided scans (orientation given)
for V in noisy_cloud partial; do
  ifmatch evaluate --benchmark data/open_world_canonical/test --clean $OW/test/clean --pairs 48 --eval-points 1000 \
    --variants $V --methods ifmatch --canonical --set infer.refine_steps=100 --out $OUT/test_canonical_${V}_refine100 --no-progress
  python data_scripts/compare_runs.py $OUT/test_canonical_shipped_corrupted/$V/results.csv \
    $OUT/test_canonical_${V}_refine100/results.csv --labels default,refine_steps=100 \
    --out $OUT/test_canonical_${V}_refine100_vs_default.md
done
# ... and on the closed-world table's 20 bodies (re-meshed, canonical frame), with and without it
for R in 0 100; do
  ifmatch evaluate --benchmark data/bench20 --clean data/humans_cpu --variants remeshed --methods ifmatch --canonical \
    --set infer.refine_steps=$R --out $OUT/closed20_canonical_refine$R --no-progress
done
python data_scripts/compare_runs.py $OUT/closed20_canonical_refine0/results.csv $OUT/closed20_canonical_refine100/results.csv \
  --labels default,refine_steps=100 --out $OUT/closed20_canonical_refine100_vs_default.md
python data_scripts/compare_runs.py $OUT/test_default_shipped_rule_unexplained/results.csv \
  $OUT/test_default_shipped_refine100/results.csv --labels default,refine_steps=100 \
  --out $OUT/test_default_shipped_refine100_vs_default.md
python data_scripts/orientation_decisions.py $OUT/test_default_shipped_refine100 --transforms $OW/test/bench/transforms.json \
  --given $OUT/test_canonical_shipped > $OUT/test_default_shipped_refine100/orientation_cost.md
# both accuracy settings together: 500 stage-2 steps and the field refinement (validation, orientation given;
# then the default pipeline on the test files)
ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch --canonical --set infer.stage2_steps=500 --set infer.refine_steps=100 \
  --out $OUT/val_canonical_s2x500_refine100 --no-progress
python data_scripts/compare_runs.py $OUT/val_canonical_refine100/results.csv $OUT/val_canonical_s2x500_refine100/results.csv \
  --labels refine,stage2_steps=500+refine --out $OUT/val_canonical_s2x500_refine100_vs_refine100.md
sharded ifmatch evaluate $TU --benchmark $OW/test/bench --clean $OW/test/clean $EV --methods ifmatch,euclidean \
  --set infer.stage2_steps=500 --set infer.refine_steps=100 --out $OUT/test_default_shipped_s2x500_refine100
python data_scripts/compare_runs.py $OUT/test_default_shipped_rule_unexplained/results.csv \
  $OUT/test_default_shipped_s2x500_refine100/results.csv --labels default,stage2_steps=500+refine \
  --out $OUT/test_default_shipped_s2x500_refine100_vs_default.md
python data_scripts/orientation_decisions.py $OUT/test_default_shipped_s2x500_refine100 \
  --transforms $OW/test/bench/transforms.json --given $OUT/test_canonical_refine100 \
  > $OUT/test_default_shipped_s2x500_refine100/orientation_cost.md
# the map refined by ZoomOut (--zoomout, i.e. infer.map_refine=zoomout; not in the paper). The fits do not depend
# on it (their cache keys leave it out), so each run starts from a copy of the matching run's fits.
with_fits() { mkdir -p $2/fits; [ -d $2/fits/ifmatch ] || cp -r $1/fits/ifmatch $2/fits/; }
# zoomout_k_init chosen on the validation bodies (orientation given, with the field refinement)
for K in 10 15 20 25 30; do
  with_fits $OUT/val_canonical_refine100 $OUT/val_canonical_refine100_zoomout_k$K
  ifmatch evaluate --benchmark data/open_world_canonical/val --clean $OW/val/clean --pairs 24 --eval-points 1000 \
    --variants remeshed --methods ifmatch --canonical --refine --zoomout --set infer.zoomout_k_init=$K \
    --out $OUT/val_canonical_refine100_zoomout_k$K --no-progress
  python data_scripts/compare_runs.py $OUT/val_canonical_refine100/results.csv \
    $OUT/val_canonical_refine100_zoomout_k$K/results.csv --labels "refine,refine+zoomout k_init=$K" \
    --out $OUT/val_canonical_refine100_zoomout_k${K}_vs_refine100.md
done
python data_scripts/compare_runs.py $OUT/val_canonical_refine100_zoomout_k20/results.csv \
  $OUT/val_canonical_refine100_zoomout_k15/results.csv --labels "k_init=20,k_init=15" \
  --out $OUT/val_canonical_refine100_zoomout_k15_vs_k20.md
# then, with k_init 20 (the default), on the test files: the default pipeline, with the field refinement, with
# both accuracy settings; the orientation given; the closed-world 20 bodies
T="--benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 --variants remeshed"
TC="--benchmark data/open_world_canonical/test --clean $OW/test/clean --pairs 48 --eval-points 1000"
CW="--benchmark data/bench20 --clean data/humans_cpu --variants remeshed --canonical"
ZO="--methods ifmatch --zoomout --no-progress"
with_fits $OUT/test_default_shipped_rule_unexplained $OUT/test_default_shipped_zoomout
ifmatch evaluate $TU $T $ZO --set infer.orient_facing_rule=unexplained --out $OUT/test_default_shipped_zoomout
with_fits $OUT/test_default_shipped_refine100 $OUT/test_default_shipped_refine100_zoomout
ifmatch evaluate $TU $T $ZO --refine --out $OUT/test_default_shipped_refine100_zoomout
with_fits $OUT/test_default_shipped_s2x500_refine100 $OUT/test_default_shipped_s2x500_refine100_zoomout
ifmatch evaluate $TU $T $ZO --refine --set infer.stage2_steps=500 --out $OUT/test_default_shipped_s2x500_refine100_zoomout
with_fits $OUT/test_canonical_refine100 $OUT/test_canonical_refine100_zoomout
ifmatch evaluate $TC --variants remeshed --canonical $ZO --refine --out $OUT/test_canonical_refine100_zoomout
# one-sided scans (meshes with a cut): with the boundary check off, to show why it is on
with_fits $OUT/test_canonical_partial_refine100 $OUT/test_canonical_partial_refine100_zoomout_unguarded
ifmatch evaluate $TC --variants partial --canonical $ZO --refine --set infer.zoomout_max_boundary=1e9 \
  --out $OUT/test_canonical_partial_refine100_zoomout_unguarded
# ... and with it (the default): every one-sided pair skipped, the maps of the run without --zoomout
with_fits $OUT/test_canonical_partial_refine100 $OUT/test_canonical_partial_refine100_zoomout
ifmatch evaluate $TC --variants partial --canonical $ZO --refine --out $OUT/test_canonical_partial_refine100_zoomout
with_fits $OUT/closed20_canonical_refine0 $OUT/closed20_canonical_zoomout
ifmatch evaluate $CW $ZO --out $OUT/closed20_canonical_zoomout
with_fits $OUT/closed20_canonical_refine100 $OUT/closed20_canonical_refine100_zoomout
ifmatch evaluate $CW $ZO --refine --out $OUT/closed20_canonical_refine100_zoomout
cmp_zo() { python data_scripts/compare_runs.py $OUT/$1/results.csv $OUT/$2/results.csv --labels "$3" --out $OUT/$4; }
cmp_zo test_default_shipped_rule_unexplained test_default_shipped_zoomout "default,zoomout" \
  test_default_shipped_zoomout_vs_default.md
cmp_zo test_default_shipped_refine100 test_default_shipped_refine100_zoomout "refine,refine+zoomout" \
  test_default_shipped_refine100_zoomout_vs_refine100.md
cmp_zo test_default_shipped_s2x500_refine100 test_default_shipped_s2x500_refine100_zoomout \
  "stage2_steps=500+refine,stage2_steps=500+refine+zoomout" test_default_shipped_s2x500_refine100_zoomout_vs_s2x500_refine100.md
cmp_zo test_default_shipped_rule_unexplained test_default_shipped_s2x500_refine100_zoomout \
  "default,stage2_steps=500+refine+zoomout" test_default_shipped_s2x500_refine100_zoomout_vs_default.md
cmp_zo test_canonical_refine100 test_canonical_refine100_zoomout "refine,refine+zoomout" \
  test_canonical_refine100_zoomout_vs_refine100.md
cmp_zo test_canonical_partial_refine100 test_canonical_partial_refine100_zoomout_unguarded \
  "refine,refine+zoomout (no boundary check)" test_canonical_partial_refine100_zoomout_unguarded_vs_refine100.md
cmp_zo closed20_canonical_refine0 closed20_canonical_zoomout "default,zoomout" closed20_canonical_zoomout_vs_default.md
cmp_zo closed20_canonical_refine100 closed20_canonical_refine100_zoomout "refine,refine+zoomout" \
  closed20_canonical_refine100_zoomout_vs_refine100.md
cmp_zo closed20_canonical_refine0 closed20_canonical_refine100_zoomout "default,refine+zoomout" \
  closed20_canonical_refine100_zoomout_vs_default.md
# the three settings together on the validation files (default pipeline: orientation decided per file)
sharded ifmatch evaluate $TU --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch --refine --zoomout --set infer.stage2_steps=500 \
  --out $OUT/val_default_shipped_s2x500_refine100_zoomout --no-progress
python data_scripts/orientation_decisions.py $OUT/val_default_shipped_s2x500_refine100_zoomout \
  --transforms $OW/val/bench/transforms.json --given $OUT/val_canonical_refine100_zoomout_k20 \
  > $OUT/val_default_shipped_s2x500_refine100_zoomout/orientation_cost.md
# the facing check's frames (infer.orient_facing_candidates): the search's other round-2 survivors fitted in full
# as well ("survivors", chosen on the validation files with the three settings, then the default) against the
# turned frame only (TU, every run above)
sharded ifmatch evaluate --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
  --variants remeshed --methods ifmatch --refine --zoomout --set infer.stage2_steps=500 \
  --out $OUT/val_default_shipped_s2x500_refine100_zoomout_survivors --no-progress
sharded ifmatch evaluate $T --methods ifmatch --refine --zoomout --set infer.stage2_steps=500 \
  --out $OUT/test_default_shipped_s2x500_refine100_zoomout_survivors --no-progress
sharded ifmatch evaluate $T --methods ifmatch --out $OUT/test_default_shipped_survivors --no-progress
for S in survivors turned; do  # the clouds (the facing check's Chamfer rule): validation first
  sharded ifmatch evaluate --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
    --variants noisy_cloud --methods ifmatch --set infer.orient_facing_candidates=$S \
    --out $OUT/val_default_shipped_noisy_cloud_$S --no-progress
done
sharded ifmatch evaluate --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 \
  --variants noisy_cloud --methods ifmatch --out $OUT/test_default_shipped_noisy_cloud_survivors --no-progress
cmp_zo val_default_shipped_s2x500_refine100_zoomout val_default_shipped_s2x500_refine100_zoomout_survivors \
  "turned frame only,survivors" val_default_shipped_s2x500_refine100_zoomout_survivors_vs_turned.md
cmp_zo test_default_shipped_s2x500_refine100_zoomout test_default_shipped_s2x500_refine100_zoomout_survivors \
  "turned frame only,survivors" test_default_shipped_s2x500_refine100_zoomout_survivors_vs_turned.md
cmp_zo test_default_shipped_rule_unexplained test_default_shipped_survivors "turned frame only,survivors (default)" \
  test_default_shipped_survivors_vs_turned.md
cmp_zo val_default_shipped_noisy_cloud_turned val_default_shipped_noisy_cloud_survivors "turned frame only,survivors" \
  val_default_shipped_noisy_cloud_survivors_vs_turned.md
cmp_zo test_default_shipped_noisy_cloud test_default_shipped_noisy_cloud_survivors "turned frame only,survivors" \
  test_default_shipped_noisy_cloud_survivors_vs_turned.md
for R in val_default_shipped_s2x500_refine100_zoomout_survivors:val:val_canonical_refine100_zoomout_k20 \
    test_default_shipped_s2x500_refine100_zoomout_survivors:test:test_canonical_refine100_zoomout \
    test_default_shipped_survivors:test:test_canonical_shipped; do
  IFS=: read -r RUN SPLIT GIVEN <<< "$R"
  python data_scripts/orientation_decisions.py $OUT/$RUN --transforms $OW/$SPLIT/bench/transforms.json \
    --given $OUT/$GIVEN > $OUT/$RUN/orientation_cost.md
done
decisions val_default_shipped_noisy_cloud_survivors $OW/val/bench/transforms.json
decisions val_default_shipped_noisy_cloud_turned $OW/val/bench/transforms.json
decisions test_default_shipped_noisy_cloud_survivors $OW/test/bench/transforms.json
# a second validation split (24 more held-out bodies, its own seed), made for the clouds' question: the test clouds
# were worse with the survivors while the 12 validation clouds were not
VALTWO=data/open_world_s1
[ -f $VALTWO/open_world.json ] || ifmatch data open-world --out $VALTWO --n-bodies 2 --n-val 24 --seed 1 \
  --variants remeshed,noisy_cloud
for V in noisy_cloud remeshed; do
  for S in survivors turned; do
    sharded ifmatch evaluate --benchmark $VALTWO/val/bench --clean $VALTWO/val/clean --pairs 48 --eval-points 1000 \
      --variants $V --methods ifmatch --set infer.orient_facing_candidates=$S --out $OUT/val2_default_shipped_${V}_$S \
      --no-progress
    decisions val2_default_shipped_${V}_$S $VALTWO/val/bench/transforms.json
  done
  cmp_zo val2_default_shipped_${V}_turned val2_default_shipped_${V}_survivors "turned frame only,survivors" \
    val2_default_shipped_${V}_survivors_vs_turned.md
done
# the one-sided (partial) scans: validation with both, then test with the survivors (the default)
for S in survivors turned; do
  sharded ifmatch evaluate --benchmark $OW/val/bench --clean $OW/val/clean --pairs 24 --eval-points 1000 \
    --variants partial --methods ifmatch --set infer.orient_facing_candidates=$S \
    --out $OUT/val_default_shipped_partial_$S --no-progress
done
sharded ifmatch evaluate --benchmark $OW/test/bench --clean $OW/test/clean --pairs 48 --eval-points 1000 \
  --variants partial --methods ifmatch --out $OUT/test_default_shipped_partial_survivors --no-progress
cmp_zo val_default_shipped_partial_turned val_default_shipped_partial_survivors "turned frame only,survivors" \
  val_default_shipped_partial_survivors_vs_turned.md
cmp_zo test_default_shipped_unexpl_partial test_default_shipped_partial_survivors "turned frame only,survivors" \
  test_default_shipped_partial_survivors_vs_turned.md
decisions val_default_shipped_partial_survivors $OW/val/bench/transforms.json
decisions val_default_shipped_partial_turned $OW/val/bench/transforms.json
decisions test_default_shipped_partial_survivors $OW/test/bench/transforms.json
# the one-sided scans of the second validation split (its 24 bodies, partial variant only), both frame settings
VALTWOP=data/open_world_s1_partial
[ -f $VALTWOP/open_world.json ] || ifmatch data open-world --out $VALTWOP --n-bodies 2 --n-val 24 --seed 1 \
  --variants partial
for S in survivors turned; do
  sharded ifmatch evaluate --benchmark $VALTWOP/val/bench --clean $VALTWOP/val/clean --pairs 48 --eval-points 1000 \
    --variants partial --methods ifmatch --set infer.orient_facing_candidates=$S \
    --out $OUT/val2_default_shipped_partial_$S --no-progress
  decisions val2_default_shipped_partial_$S $VALTWOP/val/bench/transforms.json
done
cmp_zo val2_default_shipped_partial_turned val2_default_shipped_partial_survivors "turned frame only,survivors" \
  val2_default_shipped_partial_survivors_vs_turned.md
