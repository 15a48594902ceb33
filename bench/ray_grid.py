"""Wall time of one comparison grid, plain ``compare`` against ``compare --ray``, on this machine; same numbers?

    python bench/ray_grid.py --out /tmp/raygrid                    # the CPU: a local Ray of every core
    python bench/ray_grid.py --out /tmp/raygrid --device cuda      # a CUDA machine: one GPU per cell

Each variant is ``python -m fibersheet compare`` in a process of its own, in a fresh folder, timed from the
outside, so each pays what a user pays (imports; Ray's start-up with --ray); Warp's kernel cache is warmed
first, for both alike. Plain runs a cell per target and method with the seeds side by side in one batch;
--ray runs a cell per seed, as many at once as Ray has cores (or GPUs) for. Writes OUT/ray_grid.json (the
device, cores, GPUs, Ray's version, the grid, wall times, whether every error agrees) and prints a table.
Needs Ray (pip install -e ".[cluster]").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import warp as wp  # noqa: E402

from bench.bench_sim import device_name, save_json  # noqa: E402
from sim import SheetSpec, hand_saddle, simulate  # noqa: E402
from sim.devices import init_warp, usable_cores  # noqa: E402

SAME = ("evaluations", "mean_error", "best_error", "std_error", "errors")


def run(args, folder: Path, ray: bool) -> dict:
    cmd = [sys.executable, "-m", "fibersheet", "compare", "--targets", args.targets, "--methods", args.methods,
           "--seeds", str(args.seeds), "--budget", str(args.budget), "--device", args.device, "--out", str(folder)]
    cmd += ["--quick"] if args.quick else ["--diameter", str(args.diameter)]
    if ray:
        cmd += ["--ray", "--cpus-per-cell", str(args.cpus_per_cell)]
        if args.device != "cpu":
            cmd += ["--gpus-per-cell", str(args.gpus_per_cell)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    (folder.parent / f"{folder.name}.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    rows = json.loads((folder / "compare.json").read_text())
    return {"ray": ray, "wall_s": wall, "rows": rows, "search_s": sum(r["wall_s"] for r in rows)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu", help="cpu, or cuda (every GPU of this machine, one per cell)")
    ap.add_argument("--targets", default="saddle,monkey_saddle")
    ap.add_argument("--methods", default="memetic,ga")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--budget", type=int, default=40, help="sheets per seed")
    ap.add_argument("--quick", action=argparse.BooleanOptionalAction, default=True,
                    help="compare's --quick sheet and population (15 voxels, population 10); --no-quick: the "
                         "paper's population on --diameter")
    ap.add_argument("--diameter", type=int, default=50, help="with --no-quick")
    ap.add_argument("--cpus-per-cell", type=float, default=1)
    ap.add_argument("--gpus-per-cell", type=float, default=1)
    ap.add_argument("--order", default="plain,ray", help="which variant runs first")
    args = ap.parse_args()
    import ray

    init_warp()
    spec = SheetSpec(diameter_voxels=15 if args.quick else args.diameter)
    simulate(hand_saddle(spec.diameter_voxels), spec=spec, device=args.device)  # warm the kernel cache
    gpus = [d.name for d in wp.get_cuda_devices()] if args.device != "cpu" else []
    payload = {"device": device_name(args.device if args.device == "cpu" else "cuda:0"), "gpus": gpus,
               "cores": usable_cores(), "ray": ray.__version__, "grid": {k: v for k, v in vars(args).items()
                                                                          if k not in ("out", "order")}, "runs": []}
    args.out.mkdir(parents=True, exist_ok=True)
    for variant in args.order.split(","):
        folder = args.out / variant
        if folder.exists():
            shutil.rmtree(folder)
        payload["runs"].append({"variant": variant, **run(args, folder, variant == "ray")})
        save_json(args.out / "ray_grid.json", payload)
    runs = {r["variant"]: r for r in payload["runs"]}
    if {"plain", "ray"} <= set(runs):
        pairs = zip(runs["plain"]["rows"], runs["ray"]["rows"])
        payload["same_numbers"] = all({k: a[k] for k in SAME} == {k: b[k] for k in SAME} for a, b in pairs)
        payload["speedup"] = runs["plain"]["wall_s"] / runs["ray"]["wall_s"]
    save_json(args.out / "ray_grid.json", payload)
    cells = len(args.targets.split(",")) * len(args.methods.split(","))
    print(f"\n{payload['device']}, {payload['cores']} cores, {len(gpus)} GPU(s), Ray {payload['ray']}; grid "
          f"{args.targets} x {args.methods} x {args.seeds} seeds, {args.budget} sheets per seed")
    print(f"{'variant':<8} {'cells':>5} {'wall s':>8} {'search s (sum)':>15}")
    for r in payload["runs"]:
        n = cells * (args.seeds if r["ray"] else 1)
        print(f"{r['variant']:<8} {n:>5} {r['wall_s']:>8.1f} {r['search_s']:>15.1f}")
    if "speedup" in payload:
        print(f"plain / ray wall: {payload['speedup']:.2f}x; same numbers: {payload['same_numbers']}")


if __name__ == "__main__":
    main()
