"""Run the hand saddle on a device and compare with the Voxelyze reference; save the heights (npz).

    python bench/check_device.py --device cuda --out result.npz [--reference DIR]
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim import SheetSpec, hand_saddle, simulate  # noqa: E402
from sim.fibers import FiberPattern  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--reference", type=Path)
    args = ap.parse_args()
    rows = {}
    designs = {"hand_saddle": hand_saddle(50), "no_fibers": FiberPattern(),
               "mixed": FiberPattern(top=((3, 5, 45, 40), (10, 40, 30, 2)), bottom=((0, 25, 49, 25),))}
    result = simulate(list(designs.values()), device=args.device)
    small = simulate(hand_saddle(25), spec=SheetSpec(diameter_voxels=25), device=args.device)
    np.savez(args.out, heights=result.heights, steps=result.steps, converged=result.converged,
             small=small.heights)
    for k, name in enumerate(designs):
        row = {"steps": int(result.steps[k]), "converged": bool(result.converged[k]),
               "residual": float(result.residual[k])}
        ref_path = args.reference / f"{name}_aligned.npy" if args.reference else None
        if ref_path and ref_path.exists():
            ref = np.load(ref_path)[2]
            inside = np.isfinite(ref)
            difference = np.abs(result.top[k][inside] - ref[inside]).sum()
            row["error_vs_voxelyze"] = float(difference / np.abs(ref[inside]).sum())
        rows[name] = row
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
