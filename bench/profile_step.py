"""Where a relaxation step's time goes, and the machine's limits to set it against; writes JSON.

    python bench/profile_step.py --device cuda --batches 1,64,512 --out bench/results/profile.json

For each batch (the hand saddle plus seeded random designs, 50-voxel sheet):
  - host split: building the model, setting up the relaxer, the step loop, the heights;
  - per-kernel device time (Warp's CUDA activity timing, kernels launched one by one, no graph);
  - the time per step when the steps are replayed as a CUDA graph, against the kernels' sum.
Once per run: the copy bandwidth (read + write) and the fp32 FMA rate of the device.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import warp as wp  # noqa: E402

from bench.bench_sim import device_name, random_designs, save_json  # noqa: E402
from sim import RelaxConfig, Relaxer, SheetModel, SheetSpec  # noqa: E402
from sim.heights import heights_from_positions  # noqa: E402

FMA_LOOP = 4096


@wp.kernel
def copy_vec4(src: wp.array(dtype=wp.vec4), dst: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    dst[i] = src[i]


@wp.kernel
def fma_loop(seed: wp.array(dtype=float), out: wp.array(dtype=float)):
    i = wp.tid()
    a = seed[i]
    b = a + 1.0
    c = a + 2.0
    d = a + 3.0
    for _ in range(FMA_LOOP):
        a = a * 0.999999 + 1.0e-7
        b = b * 0.999999 + 1.0e-7
        c = c * 0.999999 + 1.0e-7
        d = d * 0.999999 + 1.0e-7
    out[i] = a + b + c + d


def timed(fn, repeats: int, device: str) -> float:
    """Median seconds of fn() over repeats, device synchronised around each."""
    times = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def machine_limits(device: str) -> dict:
    cuda = wp.get_device(device).is_cuda
    count = (1 << 26) if cuda else (1 << 22)  # 1 GiB or 64 MiB per array
    src = wp.ones(count, dtype=wp.vec4, device=device)
    dst = wp.zeros(count, dtype=wp.vec4, device=device)
    wp.launch(copy_vec4, dim=count, inputs=[src, dst], device=device)
    t = timed(lambda: wp.launch(copy_vec4, dim=count, inputs=[src, dst], device=device), 10, device)
    bandwidth = 2 * 16 * count / t
    threads = (1 << 22) if cuda else (1 << 12)
    seed = wp.ones(threads, dtype=float, device=device)
    out = wp.zeros(threads, dtype=float, device=device)
    wp.launch(fma_loop, dim=threads, inputs=[seed, out], device=device)
    t = timed(lambda: wp.launch(fma_loop, dim=threads, inputs=[seed, out], device=device), 5, device)
    flops = 2 * 4 * FMA_LOOP * threads / t
    return {"copy_bandwidth_gb_s": bandwidth / 1e9, "fp32_fma_tflops": flops / 1e12}


def kernel_split(relaxer: Relaxer, steps: int) -> dict:
    """Mean device microseconds per launch of each kernel over ``steps`` un-captured steps."""
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    for _ in range(steps):
        relaxer._step()
    results = wp.timing_end()
    total = defaultdict(float)
    for r in results:
        total[r.name] += r.elapsed
    return {name: 1e3 * ms / steps for name, ms in sorted(total.items())}


def profile_batch(batch: int, device: str, config: RelaxConfig, spec: SheetSpec) -> dict:
    designs = random_designs(batch, spec.diameter_voxels, seed=0)
    cuda = wp.get_device(device).is_cuda
    t0 = time.perf_counter()
    model = SheetModel.build(designs, spec, device=device)
    wp.synchronize_device(device)
    t1 = time.perf_counter()
    relaxer = Relaxer(model, config)
    wp.synchronize_device(device)
    t2 = time.perf_counter()
    out = relaxer.run()
    t3 = time.perf_counter()
    heights_from_positions(model.grid, out.positions, model.voxel_size_m)
    t4 = time.perf_counter()
    row = {"batch": batch, "build_s": t1 - t0, "setup_s": t2 - t1, "run_s": t3 - t2, "heights_s": t4 - t3,
           "steps_max": int(out.steps.max()), "steps_median": float(statistics.median(out.steps.tolist()))}
    if cuda:
        fresh = Relaxer(model, config)
        row["kernel_us"] = kernel_split(fresh, 200)
        row["kernels_us_per_step"] = sum(row["kernel_us"].values())
        fresh = Relaxer(model, config)
        t0 = time.perf_counter()
        fresh._chunk()  # capture, then one replay
        wp.synchronize_device(device)
        row["capture_and_first_chunk_s"] = time.perf_counter() - t0
        chunk = timed(fresh._chunk, 5, device)
        row["chunk_s"] = chunk
        row["graph_us_per_step"] = 1e6 * chunk / config.check_every
    else:
        fresh = Relaxer(model, config)
        row["loop_us_per_step"] = 1e6 * timed(fresh._step, 20, device)
    row["run_us_per_step"] = 1e6 * row["run_s"] / row["steps_max"]
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    config = RelaxConfig()
    report = {"device": device_name(args.device), "limits": machine_limits(args.device), "batches": []}
    print(json.dumps(report["limits"]), flush=True)
    profile_batch(1, args.device, config, spec)  # compile
    for batch in [int(b) for b in args.batches.split(",")]:
        row = profile_batch(batch, args.device, config, spec)
        report["batches"].append(row)
        print(json.dumps(row), flush=True)
        save_json(args.out, report)
    print(f"\n{report['device']}: {report['limits']['copy_bandwidth_gb_s']:.0f} GB/s copy, "
          f"{report['limits']['fp32_fma_tflops']:.1f} TFLOP/s fp32")
    for r in report["batches"]:
        per_step = r.get("graph_us_per_step", r.get("loop_us_per_step"))
        print(f"batch {r['batch']:>5}: build {r['build_s']:.3f} s, setup {r['setup_s']:.3f} s, run {r['run_s']:.2f} s "
              f"({r['steps_max']} steps), heights {r['heights_s']:.3f} s; {per_step:.1f} us/step "
              + (f"(kernels {r['kernels_us_per_step']:.1f})" if "kernels_us_per_step" in r else ""))


if __name__ == "__main__":
    main()
