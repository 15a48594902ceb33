#!/usr/bin/env bash
# One GPU benchmark stage on a CUDA machine, results in $OUT/<stage>-<name>.tgz (default OUT: /tmp/out).
#   bench/gpu_run.sh STAGE [TREE]
# TREE is the source tree to time (default: this checkout; .before holds the previous version's sim/).
# NAME renames the result (default: the tree's folder name). Warp must be importable: installed, or its
# folder on PYTHONPATH, which is kept (TREE goes in front of it).
set -u
stage=$1
tree=${2:-$PWD}
name=${NAME:-$(basename "$tree")}
out=${OUT:-/tmp/out}/$stage-$name
mkdir -p "$out"
export PYTHONPATH="$tree${PYTHONPATH:+:$PYTHONPATH}"
cd "$tree"
python3 -c "import warp" 2> /dev/null || {
  echo "gpu_run.sh: warp is not importable: pip install warp-lang, or put its folder on PYTHONPATH" >&2; exit 1; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,clocks.max.mem --format=csv > "$out/gpu.csv"
case $stage in
  check) t0=$EPOCHREALTIME; python3 bench/check_device.py --device cuda --out "$out/check.npz" > "$out/check.json"
         python3 -c "print('first_run_s', $EPOCHREALTIME - $t0)" | tee "$out/wall.txt" ;;
  profile) python3 bench/profile_step.py --device cuda --batches "${BATCHES:-1,64,512}" --out "$out/profile.json" ;;
  bench) python3 bench/bench_sim.py --device cuda --batches "${BATCHES:-1,8,64,256,1024}" \
           --repeats "${REPEATS:-3}" --out "$out/bench.json" ;;
  shards) python3 bench/check_shards.py --device cuda --batch "${BATCH:-64}" --shards 1,2,4 --out "$out/shards.json" ;;
  sweep) python3 bench/sweep_relax.py --device cuda --batch "${BATCH:-512}" --out "$out/sweep.json" ;;
  multigpu) python3 bench/multi_gpu.py --out "$out" | tee "$out/multi_gpu.txt" ;;
  raygrid) python3 bench/ray_grid.py --device cuda --out "$out" | tee "$out/ray_grid.txt" ;;
  ga) t0=$EPOCHREALTIME
      python3 -m fibersheet evolve --device cuda --target "${TARGET:-saddle}" --trials 3 --out "$out/run" \
        > "$out/ga.log" 2> "$out/ga.err"
      python3 -c "print('wall_s', $EPOCHREALTIME - $t0)" | tee "$out/wall.txt"; tail -3 "$out/ga.log" ;;
esac
find "$out" -name checkpoint.pkl -delete  # the runs' state, not results
tar -C "${OUT:-/tmp/out}" -czf "${OUT:-/tmp/out}/$stage-$name.tgz" "$stage-$name" && rm -rf "$out"
