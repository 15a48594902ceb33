"""Several GPUs in one batch (``--device cuda:all``) against one (``cuda:0``): bitwise the same, and how much faster.

    python bench/multi_gpu.py --out /tmp/multigpu                         # a machine with 2 or more GPUs
    python bench/multi_gpu.py --out /tmp/multigpu --study-generations 10   # a short dry run (one GPU will do)

For each batch (512 and 2,048 by default; bench_sim's designs: the hand saddle and seeded random ones) the
batch runs on cuda:0 and on every GPU (one shard each), each warmed up and then timed ``--repeats`` times
(median), and every output array is compared bit for bit. Then the paper's GA study (bench/ga_study.py: the
saddle, population 20, 120 generations, 3 trials) runs on cuda:0 and on cuda:all: wall times, and whether
the histories and designs are the same. (bench/check_shards.py --device cuda:all --shards 1,2 checks the
split alone.) Writes OUT/multi_gpu.json as it goes (GPU names and count, every row), prints a table last,
and exits non-zero if any result differs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import warp as wp  # noqa: E402

from bench.bench_sim import random_designs, save_json, time_batch  # noqa: E402
from bench.ga_study import study  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402
from sim.devices import init_warp  # noqa: E402

FIELDS = ("heights", "positions", "materials", "converged", "diverged", "steps", "residual")


def same_result(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in FIELDS)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--batches", default="512,2048")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--study-generations", type=int, default=120, help="0: no GA study")
    args = ap.parse_args()
    init_warp()
    gpus = [d.name for d in wp.get_cuda_devices()]
    if not gpus:
        raise SystemExit("no CUDA device is visible here")
    if len(gpus) < 2:
        print(f"warning: one GPU ({gpus[0]}): cuda:all is cuda:0, so this is only a dry run", file=sys.stderr)
    spec, config = SheetSpec(diameter_voxels=args.diameter), RelaxConfig()
    payload = {"gpus": gpus, "count": len(gpus), "diameter_voxels": args.diameter, "batches": [], "study": None}
    args.out.mkdir(parents=True, exist_ok=True)
    for batch in [int(b) for b in args.batches.split(",")]:
        designs = random_designs(batch, args.diameter, seed=0)
        one_s, one_all, one = time_batch(designs, spec, config, "cuda:0", args.repeats)
        all_s, all_all, every = time_batch(designs, spec, config, "cuda:all", args.repeats)
        row = {"batch": batch, "one_gpu_s": one_s, "all_gpus_s": all_s, "one_gpu_s_all": one_all,
               "all_gpus_s_all": all_all, "speedup": one_s / all_s, "evals_per_s_one": batch / one_s,
               "evals_per_s_all": batch / all_s, "steps_max": int(one.steps.max()),
               "bitwise_equal": same_result(one, every)}
        payload["batches"].append(row)
        print(json.dumps(row), flush=True)
        save_json(args.out / "multi_gpu.json", payload)
    if args.study_generations:
        runs = {}
        for device in ("cuda:0", "cuda:all"):
            folder = args.out / f"study-{device.replace(':', '-')}"
            if folder.exists():
                shutil.rmtree(folder)
            runs[device] = study(folder, device, generations=args.study_generations)
            runs[device]["history"] = json.loads((folder / "history.json").read_text())
            runs[device]["designs"] = json.loads((folder / "best.json").read_text())["designs"]
        one, every = runs["cuda:0"], runs["cuda:all"]
        payload["study"] = {"one_gpu": {k: v for k, v in one.items() if k not in ("history", "designs")},
                            "all_gpus": {k: v for k, v in every.items() if k not in ("history", "designs")},
                            "speedup": one["wall_s"] / every["wall_s"],
                            "same": one["history"] == every["history"] and one["designs"] == every["designs"]}
        print(json.dumps(payload["study"]), flush=True)
        save_json(args.out / "multi_gpu.json", payload)
    print(f"\n{len(gpus)} GPU(s): {', '.join(gpus)}; {args.diameter}-voxel sheet")
    print(f"{'what':<22} {'1 GPU s':>9} {'all GPUs s':>11} {'speed-up':>9} {'bitwise':>8}")
    for r in payload["batches"]:
        print(f"{'batch ' + str(r['batch']):<22} {r['one_gpu_s']:>9.2f} {r['all_gpus_s']:>11.2f} "
              f"{r['speedup']:>8.2f}x {str(r['bitwise_equal']):>8}")
    s = payload["study"]
    if s:
        print(f"{'GA study, ' + str(args.study_generations) + ' gen.':<22} {s['one_gpu']['wall_s']:>9.1f} "
              f"{s['all_gpus']['wall_s']:>11.1f} {s['speedup']:>8.2f}x {str(s['same']):>8}")
    if not all(r["bitwise_equal"] for r in payload["batches"]) or (s and not s["same"]):
        raise SystemExit("several GPUs gave another result than one")


if __name__ == "__main__":
    main()
