"""Does starting a child's relaxation from its parent's settled state save steps, and does it move the shape?

Random parents (uniform endpoints, the paper's draw) are settled from rest; each gets children with one fiber
redrawn, settled twice: from rest (the simulator as it is) and from the parent's settled displacements and
rotations with the inflation already full. Both are also compared with the children settled from rest to a
100 times tighter tolerance, the nearest to the true equilibrium, so that the warm start's change of shape
reads against the solver's own miss. Writes warm_start.json: steps, and the distances between shapes
(sum |dh| / sum |h| over the disc's top heights).

    python bench/warm_start.py --diameter 25 --parents 8 --children 4 --out /tmp/warm
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import warp as wp

from sim.devices import resolve_devices
from sim.fibers import FiberPattern
from sim.heights import heights_from_positions
from sim.model import SheetModel
from sim.solver import Relaxer, relax
from sim.spec import RelaxConfig, SheetSpec


def settle(genomes, n, device, start=None, config=RelaxConfig()):
    """(outcome, top heights (B, n, n), settled disp, settled rot, seconds); from ``start`` (disp, rot) if
    given."""
    spec = SheetSpec(diameter_voxels=n)
    model = SheetModel.build([FiberPattern.from_array(g[0].tolist(), g[1].tolist(), n) for g in genomes],
                             [spec] * len(genomes), device=device)
    # From a settled state the inflation is already full: no ramp.
    relaxer = Relaxer(model, config if start is None else dataclasses.replace(config, ramp_steps=1))
    if start is not None:
        relaxer.state.disp.assign(start[0])
        relaxer.state.rot.assign(start[1])
    t0 = time.perf_counter()
    out = relax([relaxer])[0]
    seconds = time.perf_counter() - t0
    top = heights_from_positions(model.grid, out.positions, model.voxel_size_m)[:, 2]
    return out, top, relaxer.state.disp.numpy(), relaxer.state.rot.numpy(), seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--parents", type=int, default=8)
    ap.add_argument("--children", type=int, default=4)
    ap.add_argument("--fibers", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    wp.config.quiet = True
    n, device = args.diameter, resolve_devices(args.device)[0]
    rng = np.random.default_rng(args.seed)
    parents = rng.integers(0, n, size=(args.parents, 2, args.fibers, 4))
    children = np.repeat(parents, args.children, axis=0)
    for c in children:
        c[rng.integers(2), rng.integers(args.fibers)] = rng.integers(0, n, size=4)
    which = np.repeat(np.arange(args.parents), args.children)
    _, _, disp, rot, _ = settle(parents, n, device)
    cold, cold_top, _, _, cold_s = settle(children, n, device)
    warm, warm_top, _, _, warm_s = settle(children, n, device, (disp[which], rot[which]))
    tight = dataclasses.replace(RelaxConfig(), tolerance=RelaxConfig().tolerance / 100)
    tight_out, tight_top, _, _, _ = settle(children, n, device, config=tight)
    apart = lambda a, b: np.nansum(np.abs(a - b), axis=(1, 2)) / np.nansum(np.abs(b), axis=(1, 2))  # noqa: E731
    moved, cold_miss, warm_miss = apart(warm_top, cold_top), apart(cold_top, tight_top), apart(warm_top, tight_top)
    result = {
        "diameter": n, "device": str(device), "children": len(children),
        "cold_steps_median": float(np.median(cold.steps)), "warm_steps_median": float(np.median(warm.steps)),
        "steps_ratio_median": float(np.median(warm.steps / cold.steps)),
        "cold_seconds": cold_s, "warm_seconds": warm_s,
        "warm_from_cold_median": float(np.median(moved)), "warm_from_cold_max": float(np.max(moved)),
        "cold_from_tight_median": float(np.median(cold_miss)), "cold_from_tight_max": float(np.max(cold_miss)),
        "warm_from_tight_median": float(np.median(warm_miss)), "warm_from_tight_max": float(np.max(warm_miss)),
        "all_converged": bool(cold.converged.all() and warm.converged.all() and tight_out.converged.all()),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "warm_start.json").write_text(json.dumps(result, indent=2))
    for key, value in result.items():
        print(f"{key:22s} {value}")


if __name__ == "__main__":
    main()
