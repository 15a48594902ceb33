"""The quick settings on reachable 25-voxel targets with every searched sheet relaxed only partly (a short ramp
and a cap on the steps; bench/NOTES.md, "Partial relaxations as a screen"), so that about the same wall time
buys more sheets; each search's best design is then settled fully and scored as ``evolve`` scores an .npy
target (offset and tilt removed).

    python bench/partial_quick.py --out DIR [--generations 37] [--ramp 150] [--steps 450] [--full]

--full runs the same searches with the settled relaxation instead (the quick run itself at --generations 15).
DIR/partial_quick.json holds each target's error and wall time; the last line is the mean.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memetic_study import reachable  # noqa: E402

from optim.methods import make_method  # noqa: E402
from optim.run import evolve  # noqa: E402
from sim import FiberPattern, RelaxConfig, SheetSpec, simulate  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--target-seed", type=int, default=4242)
    ap.add_argument("--generations", type=int, default=37, help="generations of 16 sheets (default %(default)s)")
    ap.add_argument("--ramp", type=int, default=150)
    ap.add_argument("--steps", type=int, default=450)
    ap.add_argument("--full", action="store_true", help="settle every searched sheet (no cap)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=25)
    search_relax = RelaxConfig() if args.full else RelaxConfig(ramp_steps=args.ramp, max_steps=args.steps)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, top in enumerate(reachable(args.targets, args.target_seed, 5, spec, "cpu")):
        path = args.out / f"reachable{i}.npy"
        np.save(path, top)
        method = make_method("memetic", fibers_per_face=5, population=16, generations=args.generations, trials=1,
                             seed=args.seed)
        t0 = time.perf_counter()
        summary = evolve(args.out / f"run{i}", str(path), method, spec, search_relax, "cpu", progress=False)
        wall = time.perf_counter() - t0
        best = summary["designs"][summary["best_trial"]]
        pattern = FiberPattern.from_dict({f: best[f] for f in ("top", "bottom")}, spec.diameter_voxels)
        settled = simulate([pattern], spec=spec)
        error = float(simulation_error(settled.top, top, align="plane")[0])
        rows.append({"target": i, "error": error, "search_error": best["error"], "wall_s": wall,
                     "sheets": summary["evaluations"]})
        print(f"reachable{i}: {error:.2%} settled ({best['error']:.2%} as searched), {wall:.0f} s", flush=True)
    (args.out / "partial_quick.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                             "rows": rows}, indent=1))
    print(f"mean {np.mean([r['error'] for r in rows]):.2%} over {len(rows)} targets, "
          f"{np.mean([r['wall_s'] for r in rows]):.0f} s a search")


if __name__ == "__main__":
    main()
