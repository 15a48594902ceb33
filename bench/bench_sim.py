"""Time the batched simulator on the paper's 50-voxel sheet; write JSON.

    python bench/bench_sim.py --device cpu --batches 1,8 --out bench/results/cpu.json
    python bench/bench_sim.py --device cuda --batches 1,8,64,512,4096

Each batch holds random 5+5-fiber designs (seeded) with the hand saddle first. The first run at each
batch size compiles or captures and is not timed; then ``--repeats`` runs are timed and the median kept.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import warp as wp  # noqa: E402

from sim import RelaxConfig, SheetSpec, hand_saddle, simulate  # noqa: E402
from sim.fibers import FiberPattern  # noqa: E402


def random_designs(count: int, n: int, seed: int) -> list[FiberPattern]:
    rng = np.random.default_rng(seed)
    designs = [hand_saddle(n)]
    while len(designs) < count:
        e = rng.integers(0, n, size=(2, 5, 4)).tolist()
        designs.append(FiberPattern(tuple(map(tuple, e[0])), tuple(map(tuple, e[1]))))
    return designs[:count]


def save_json(path, payload):
    """Write payload as JSON if a path was given; called after every row, so a run cut short keeps its rows."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=1))


def device_name(device: str) -> str:
    d = wp.get_device(device)
    return d.name if d.is_cuda else f"cpu ({platform.processor() or platform.machine()})"


def time_batch(designs, spec, config, device, repeats: int, **kwargs):
    """(median wall s, every timed wall s, the last result): one untimed run to compile and capture, then
    ``repeats`` timed ones."""
    simulate(designs, spec=spec, config=config, device=device, **kwargs)  # warm-up: compile, capture
    times, result = [], None
    for _ in range(repeats):
        wp.synchronize()  # every device, so a list or cuda:all starts from idle too
        t0 = time.perf_counter()
        result = simulate(designs, spec=spec, config=config, device=device, **kwargs)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, result


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--method", default="fire", choices=["fire", "damped"])
    ap.add_argument("--max-steps", type=int, default=30_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shards", type=int, help="split each batch into this many shards (default: simulate's)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    spec = SheetSpec(diameter_voxels=args.diameter)
    config = RelaxConfig(method=args.method, max_steps=args.max_steps)
    rows = []
    for batch in [int(b) for b in args.batches.split(",")]:
        designs = random_designs(batch, args.diameter, args.seed)
        kwargs = {} if args.shards is None else {"shards": args.shards}
        wall, times, result = time_batch(designs, spec, config, args.device, args.repeats, **kwargs)
        row = {
            "device": device_name(args.device), "batch": batch, "shards": args.shards, "diameter_voxels": args.diameter,
            "method": args.method, "wall_s_median": wall, "wall_s_all": times,
            "evals_per_s": batch / wall,
            "steps_median": float(np.median(result.steps)), "steps_max": int(result.steps.max()),
            "steps_hand_saddle": int(result.steps[0]),
            "converged_fraction": float(result.converged.mean()), "diverged": int(result.diverged.sum()),
            "residual_median": float(np.median(result.residual)),
            "tolerance": config.tolerance,
            "ms_per_step_per_sheet": 1e3 * wall / (batch * float(result.steps.max())),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        save_json(args.out, rows)
    print(f"\n{'device':<28} {'batch':>6} {'evals/s':>10} {'wall s':>8} {'steps med/max':>14} {'conv':>5}")
    for r in rows:
        print(f"{r['device']:<28} {r['batch']:>6} {r['evals_per_s']:>10.2f} {r['wall_s_median']:>8.2f} "
              f"{r['steps_median']:>7.0f}/{r['steps_max']:<6} {r['converged_fraction']:>5.2f}")


if __name__ == "__main__":
    main()
