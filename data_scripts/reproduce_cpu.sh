#!/usr/bin/env bash
# How the shipped model (ifmatch/assets/model_cpu.pt) and the README's results were made, step by step.
# Every step is resumable or cached; on 2 CPU cores the whole script takes a few hours (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1   # one torch thread: two OpenMP threads crawl when anything else holds a core

# 1. data: 500 train + 20 test anny bodies of the classic family (the shipped model's; the command's default is
#    the wide family since 2026-12-17), decimated watertight topology (1,229 vertices), seed 0
ifmatch data humans --out data/humans_cpu --n-train 500 --n-test 20 --seed 0 --topology notoes_collapse10pc \
  --family classic

# 2. the model (paper losses and weights, cpu preset sizes) and the surface-only template baseline
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_seed0 --resume --set train.num_threads=1
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_surface_only_seed0 --resume \
    --set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0 --set train.num_threads=1

# 3. the same model with the public code's loss weights, two seeds; a validation split (seed 101) chooses
#    between the four models (weight set by the two-seed mean, then the better seed), and the choice ships
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_seed1 --resume \
    --set train.seed=1 --set train.max_minutes=none
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_upstream_seed0 --resume --loss-weights upstream \
    --set train.max_minutes=none
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_upstream_seed1 --resume --loss-weights upstream \
    --set train.seed=1 --set train.max_minutes=none
python data_scripts/select_on_validation.py --bench data/valbench4_models --out results/validation_models \
    --variants remeshed,noisy_cloud,missing_parts,outliers_noise,clutter \
    --checkpoints "paper s0=runs/cpu_seed0/last.pt,paper s1=runs/cpu_seed1/last.pt,upstream s0=runs/cpu_upstream_seed0/last.pt,upstream s1=runs/cpu_upstream_seed1/last.pt"
python data_scripts/export_model.py runs/cpu_upstream_seed0/last.pt ifmatch/assets/model_cpu.pt \
    --command "ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_upstream_seed0 --loss-weights upstream --set train.max_minutes=none"

# Every `ifmatch evaluate` below takes the files' frame as canonical (--canonical): these bodies are generated in
# the model's frame, and the tables were measured before the orientation search became evaluate's default.
# a benchmark of every variant of the first N test bodies (seed 0), scored by the shipped model, Euclidean NN,
# ZoomOut and the surface-only baseline: data/testN, data/benchN, results/benchN_{ifmatch,surface_only}
bench_of_first() {
    local n=$1
    python data_scripts/subset_split.py data/humans_cpu "data/test$n" -n "$n"
    ifmatch data variants --data "data/test$n" --out "data/bench$n" --seed 0
    ifmatch evaluate --canonical --benchmark "data/bench$n" --checkpoint ifmatch/assets/model_cpu.pt \
        --methods ifmatch,euclidean,zoomout --out "results/bench${n}_ifmatch"
    ifmatch evaluate --canonical --benchmark "data/bench$n" --surface-only-checkpoint runs/cpu_surface_only_seed0/last.pt \
        --methods surface_only --out "results/bench${n}_surface_only"
}

# 4. the 6-body benchmark
bench_of_first 6
python data_scripts/merge_tables.py results/bench6_ifmatch/results.json \
    results/bench6_surface_only/results.json --out results/bench6_table.md

# 5. the README's 4-body table (data/test4, data/bench4), the spread over a second training seed
bench_of_first 4
ifmatch evaluate --canonical --benchmark data/bench4 --checkpoint runs/cpu_upstream_seed1/last.pt --methods ifmatch \
    --out results/bench4_upstream_seed1
python data_scripts/seed_spread.py results/bench4_ifmatch/results.json results/bench4_upstream_seed1/results.json \
    --labels "seed 0 (shipped),seed 1" --out results/seed_spread.md
# the paper-weight model of the earlier README (runs/cpu_seed0), the trim option (reported, chosen in step 6),
# the surface-only baseline with the public code's weights; one table with every column and curve
ifmatch evaluate --canonical --benchmark data/bench4 --checkpoint runs/cpu_seed0/last.pt --methods ifmatch \
    --out results/bench4_paper_seed0
ifmatch evaluate --canonical --benchmark data/bench4 --methods ifmatch --set infer.chamfer_trim=0.1 \
    --out results/bench4_upstream_trim01
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_surface_only_upstream_seed0 --resume \
    --loss-weights upstream --set loss.sdr=0 --set loss.sdr_surface=0 --set loss.smooth=0 --set loss.vol=0 \
    --set train.max_minutes=none
ifmatch evaluate --canonical --benchmark data/bench4 --surface-only-checkpoint runs/cpu_surface_only_upstream_seed0/last.pt \
    --methods surface_only --out results/bench4_surface_only_upstream
python data_scripts/merge_tables.py results/bench4_paper_seed0/results.json results/bench4_ifmatch/results.json \
    results/bench4_surface_only/results.json results/bench4_upstream_trim01/results.json \
    results/bench4_surface_only_upstream/results.json \
    --rename "results/bench4_paper_seed0/results.json:ifmatch=ifmatch (paper weights)" \
    --rename "results/bench4_ifmatch/results.json:ifmatch=ifmatch (shipped)" \
    --rename "results/bench4_surface_only/results.json:surface_only=surface_only (paper weights)" \
    --rename "results/bench4_upstream_trim01/results.json:ifmatch=ifmatch trim 0.1" \
    --rename "results/bench4_surface_only_upstream/results.json:surface_only=surface_only (upstream weights)" \
    --curves docs/results/bench4 --out docs/results/bench4/table_all_methods.md

# 6. inference choice on an independent validation stream (seed 101), never on the test bodies
python data_scripts/select_on_validation.py --out results/validation_trim_upstream

# 7. ablations (the two existing runs are copied in: same config; the folder names are the config hashes that
#    ifmatch.studies.ablations.training_groups(None, "cpu", ["train.seed=0", "train.max_minutes=none"]) prints),
#    training size, sweeps
mkdir -p results/ablations_cpu/ours-46e69420 results/ablations_cpu/wo_field_reg-dd3369b7
cp -n runs/cpu_seed0/last.pt results/ablations_cpu/ours-46e69420/
cp -n runs/cpu_surface_only_seed0/last.pt results/ablations_cpu/wo_field_reg-dd3369b7/
bash data_scripts/ablations_cpu.sh
mkdir -p results/training_size_cpu/n500/ifmatch-46e69420 results/training_size_cpu/n500/surface_only-dd3369b7
cp -n runs/cpu_seed0/last.pt results/training_size_cpu/n500/ifmatch-46e69420/
cp -n runs/cpu_surface_only_seed0/last.pt results/training_size_cpu/n500/surface_only-dd3369b7/
ifmatch experiments training-size --data data/humans_cpu --bench data/bench4 --out results/training_size_cpu \
    --preset cpu --sizes 100,500 --seed 0 --set train.max_minutes=none
#    1,000 and 2,000 bodies: a larger folder of the same seed (same 20 test bodies, named tr_reg_2000..),
#    scored on the same data/bench4 (--clean: its ground truth); then one table for all four sizes
ifmatch data humans --out data/humans_2000 --n-train 2000 --n-test 20 --seed 0 --topology notoes_collapse10pc \
  --family classic
ifmatch experiments training-size --data data/humans_2000 --clean data/humans_cpu --bench data/bench4 \
    --out results/training_size_cpu_large --preset cpu --sizes 1000,2000 --seed 0 --set train.max_minutes=none
python data_scripts/merge_training_size.py results/training_size_cpu/training_size.json \
    results/training_size_cpu_large/training_size.json --out docs/results/training_size
ifmatch experiments sweeps --data data/humans_cpu --out results/sweeps_cpu \
    --surface-only-checkpoint runs/cpu_surface_only_seed0/last.pt --bodies 4 --seed 0
