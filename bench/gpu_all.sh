#!/usr/bin/env bash
# The GPU stages in two calls (each under the device's 10-minute limit), most important first, each under
# its own time limit so that one slow stage costs only itself. Results: $OUT/<stage>-<tree>.tgz.
#   bench/gpu_all.sh 1|2   (from the checkout, warp on PYTHONPATH, the previous version in .before)
run() { local t=$1; shift; echo "== $* (limit ${t}s)"; timeout "$t" "$@" || echo "!! $* ended with $?"; }
if [ "${1:-1}" = 1 ]; then
  run 90 bash bench/gpu_run.sh check
  run 120 bash bench/gpu_run.sh ga
  BATCHES=1,8,64,512,2048 REPEATS=3 run 100 bash bench/gpu_run.sh bench
  BATCHES=1,8,64,512,2048 REPEATS=3 run 120 bash bench/gpu_run.sh bench .before
  BATCHES=1,64,512 run 45 bash bench/gpu_run.sh profile
  BATCH=64 run 30 bash bench/gpu_run.sh shards
else
  NAME=before run 200 bash bench/gpu_run.sh ga .before
  BATCH=512 run 200 bash bench/gpu_run.sh sweep
fi
ls -l "${OUT:-/tmp/out}"
