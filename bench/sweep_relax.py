"""Steps to settle under variants of the relaxation settings, and how far each moves the settled shape.

    python bench/sweep_relax.py --device cuda --batch 512 --out bench/results/sweep.json
    python bench/sweep_relax.py --variants '{"dt_max": 1.5}' '{"ramp_steps": 200}'

Every variant's top-layer heights are compared, sheet by sheet (sum |dh| / sum |h|), with the equilibrium:
the same designs relaxed to a far tighter test (``--reference``; with motion in the residual, 1e-7 is below
the float32 floor, so the reference runs its full ``--reference-steps``). The default
``RelaxConfig()`` runs first; a faster variant is worth keeping only if it lands no farther from the
equilibrium than the default does.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_sim import device_name, random_designs, save_json  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402

DEFAULT_VARIANTS = [
    {"motion_weight": 0.0, "settle_steps": 1}, {"settle_steps": 1}, {"settle_steps": 5}, {"settle_steps": 20},
    {"tolerance": 2e-6}, {"dt_max": 1.2},
]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--variants", nargs="*", type=json.loads)
    ap.add_argument("--pick", help="comma-separated indices: time only these of the batch's designs "
                         "(put 0, the hand saddle, first: the saddle-scale column divides by the first sheet)")
    ap.add_argument("--reference", type=json.loads,
                    default={"tolerance": 1e-7, "motion_weight": 1.0, "settle_steps": 50},
                    help="RelaxConfig overrides of the equilibrium run (JSON)")
    ap.add_argument("--reference-steps", type=int, default=30_000)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    designs = random_designs(args.batch, args.diameter, args.seed)
    if args.pick:
        designs = [designs[int(k)] for k in args.pick.split(",")]
    variants = [{}] + (args.variants if args.variants is not None else DEFAULT_VARIANTS)
    simulate(designs[:1], spec=spec, device=args.device)  # compile
    tight = RelaxConfig(**{"max_steps": args.reference_steps, **args.reference})
    reference = simulate(designs, spec=spec, config=tight, device=args.device)
    base = np.nan_to_num(reference.top)
    print(f"reference: {json.dumps(args.reference)}, steps median {np.median(reference.steps):.0f} max "
          f"{reference.steps.max()}, settled {reference.converged.mean():.2f}", flush=True)
    rows = []
    for overrides in variants:
        try:
            config = RelaxConfig(**overrides)
        except (TypeError, ValueError) as err:  # a setting this version lacks
            print(f"skip {overrides}: {err}", flush=True)
            continue
        t0 = time.perf_counter()
        result = simulate(designs, spec=spec, config=config, device=args.device)
        wall = time.perf_counter() - t0
        top = np.nan_to_num(result.top)
        off = np.abs(top - base).sum(axis=(1, 2))
        deviation = off / np.maximum(np.abs(base).sum(axis=(1, 2)), 1e-30)
        # The same distance on the scale an optimizer sees: relative to the hand saddle's shape (sheet 0).
        on_saddle = off / np.abs(base[0]).sum()
        steps = result.steps
        row = {"device": device_name(args.device), "batch": args.batch, "overrides": overrides, "wall_s": wall,
               "steps_median": float(np.median(steps)), "steps_p90": float(np.percentile(steps, 90)),
               "steps_max": int(steps.max()), "steps_mean": float(steps.mean()),
               "converged": float(result.converged.mean()), "diverged": int(result.diverged.sum()),
               "reference": args.reference, "reference_steps_max": int(reference.steps.max()),
               "deviation_median": float(np.median(deviation)), "deviation_max": float(deviation.max()),
               "saddle_scale_median": float(np.median(on_saddle)), "saddle_scale_max": float(on_saddle.max()),
               "deviation": deviation.tolist(), "steps": steps.tolist()}
        rows.append(row)
        print(json.dumps(row), flush=True)
        save_json(args.out, rows)
    print(f"\n{'variant':<58} {'steps med/p90/max':>20} {'conv':>5} {'off med/max':>16} {'saddle-scale':>16} "
          f"{'wall':>6}")
    for r in rows:
        print(f"{json.dumps(r['overrides']):<58} {r['steps_median']:>7.0f}/{r['steps_p90']:>5.0f}/{r['steps_max']:<6} "
              f"{r['converged']:>5.2f} {r['deviation_median']:>7.2%}/{r['deviation_max']:<7.2%} "
              f"{r['saddle_scale_median']:>7.2%}/{r['saddle_scale_max']:<7.2%} {r['wall_s']:>6.1f}")


if __name__ == "__main__":
    main()
