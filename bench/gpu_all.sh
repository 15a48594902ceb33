#!/usr/bin/env bash
# The GPU stages on a CUDA machine, most important first, each under its own time limit so that one slow
# stage costs only itself; part 1 takes under 10 minutes. Results: $OUT/<stage>-<tree>.tgz (8 files at most).
#   bench/gpu_all.sh 1|2|settle   (from the checkout; warp importable, installed or on PYTHONPATH; the
#                                  previous version in .before)
run() { local t=$1; shift; echo "== $* (limit ${t}s)"; timeout "$t" "$@" || echo "!! $* ended with $?"; }
if [ "${1:-1}" = 1 ]; then
  run 60 bash bench/gpu_run.sh check
  run 100 bash bench/gpu_run.sh ga
  BATCHES=1,8,64,512,2048 REPEATS=3 run 100 bash bench/gpu_run.sh bench
  BATCHES=1,8,64,512,2048 REPEATS=3 run 100 bash bench/gpu_run.sh bench .before
  BATCHES=1,64,512 run 45 bash bench/gpu_run.sh profile
  BATCH=64 run 30 bash bench/gpu_run.sh shards
  BATCH=512 run 120 bash bench/gpu_run.sh sweep
elif [ "$1" = 2 ]; then
  NAME=before run 200 bash bench/gpu_run.sh ga .before
else  # the GA study with the force-only settle test, for its cost against the default
  mkdir -p "${OUT:-/tmp/out}/study"
  run 120 python3 bench/ga_study.py --out /tmp/study-old --relax '{"motion_weight": 0.0, "settle_steps": 1}'
  cp /tmp/study-old/study.json "${OUT:-/tmp/out}/study/old.json"
fi
ls -l "${OUT:-/tmp/out}"
