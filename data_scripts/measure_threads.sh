#!/usr/bin/env bash
# The measurement behind ifmatch's thread policy (docs/threads.md). One fit of a posed 13k-vertex body with the
# shipped model (`python -m ifmatch.bench infer`, a fixed number of steps so that every run does the same work,
# no wall-time cap), with 1 and 2 torch threads, beside 0, 1 and 2 busy processes
# (`python3 -c 'while True: pass'`). The six settings run in turn, ROUNDS times, so that drift in the rest of
# the machine's load hits them alike. One tab-separated line per run: the fit's wall and CPU seconds, seconds
# per step of each stage, the load average before the run. A run over CAP seconds is stopped (">CAP").
#   usage: data_scripts/measure_threads.sh [ROUNDS] [CAP]   (about 10 min per round on the 2-core machine)
set -euo pipefail
rounds=${1:-2}
cap=${2:-900}
PY=${PY:-python}
STEPS=(--set infer.stage1_steps=40 --set infer.stage2_steps=80 --set infer.patience=0 --set infer.n_restarts=1
       --set infer.time_budget_s=none)
busy_pids=()
stop_busy() { for p in "${busy_pids[@]}"; do kill "$p" 2>/dev/null || true; done; busy_pids=(); }
trap stop_busy EXIT
printf 'round\tbusy\tthreads\tfit_wall_s\tfit_cpu_s\tstage1_s_per_step\tstage2_s_per_step\tload1_before\n'
for r in $(seq "$rounds"); do
  for busy in 0 1 2; do
    # each busy process in its own session, like other people's work (Linux's autogroup scheduler shares the
    # CPU between sessions first, so a busy loop started from this script's session would only compete with it)
    for i in $(seq "$busy"); do setsid python3 -c 'while True: pass' & busy_pids+=($!); done
    sleep 1
    for threads in 1 2; do
      load=$(cut -d' ' -f1 /proc/loadavg)
      if line=$(timeout "$cap" $PY -m ifmatch.bench infer --preset cpu --threads "$threads" --geodesic-sources 1 \
                  "${STEPS[@]}" 2>/dev/null | tail -n 1); then
        echo "$line" | $PY -c "import json, sys
r = json.loads(sys.stdin.read())
print('\t'.join(['$r', '$busy', str(r['torch_threads']), f\"{r['seconds_per_shape']:.1f}\",
                 f\"{r['cpu_seconds_per_shape']:.1f}\", f\"{r['stage1_seconds'] / r['stage1_steps_run']:.3f}\",
                 f\"{r['stage2_seconds'] / r['stage2_steps_run']:.3f}\", '$load']))"
      else
        printf '%s\t%s\t%s\t>%s\t-\t-\t-\t%s\n' "$r" "$busy" "$threads" "$cap" "$load"
      fi
    done
    stop_busy
  done
done
