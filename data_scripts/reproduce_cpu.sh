#!/usr/bin/env bash
# How the shipped model (ifmatch/assets/model_cpu.pt) and the README's results were made, step by step.
# Every step is resumable or cached; on 2 CPU cores the whole script takes a few hours (see README).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1   # one torch thread: two OpenMP threads crawl when anything else holds a core

# 1. data: 500 train + 20 test anny bodies, decimated watertight topology (1,229 vertices), seed 0
ifmatch data humans --out data/humans_cpu --n-train 500 --n-test 20 --seed 0 --topology notoes_collapse10pc

# 2. the model (paper losses and weights, cpu preset sizes) and the surface-only template baseline
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_seed0 --set train.num_threads=1
ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_surface_only_seed0 \
    --set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0 --set train.num_threads=1

# 3. ship it
python data_scripts/export_model.py runs/cpu_seed0/last.pt ifmatch/assets/model_cpu.pt \
    --command "ifmatch train --preset cpu --data data/humans_cpu --out runs/cpu_seed0"

# 4. the benchmark: every variant of the first 6 test bodies, seed 0
python data_scripts/subset_split.py data/humans_cpu data/test6 -n 6
ifmatch data variants --data data/test6 --out data/bench6 --seed 0
ifmatch evaluate --benchmark data/bench6 --checkpoint ifmatch/assets/model_cpu.pt \
    --methods ifmatch,euclidean,zoomout --out results/bench6_ifmatch
ifmatch evaluate --benchmark data/bench6 --surface-only-checkpoint runs/cpu_surface_only_seed0/last.pt \
    --methods surface_only --out results/bench6_surface_only
python data_scripts/merge_tables.py results/bench6_ifmatch/results.json \
    results/bench6_surface_only/results.json --out results/bench6_table.md
