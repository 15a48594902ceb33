"""CMA-ES with and without restarts (``CMAConfig.restart_below``) on the same target, seeds and budget.

On the rounded encoding a converged strategy asks mostly for designs it has simulated, which cost no sheets:
without restarts a run can end its generations with much of its budget unspent. Target: the shape of a known
design (the tests' 2 + 2 fibers on the 15-voxel sheet by default), so 0 % is reachable. Writes
cmaes_restarts.json: each variant's best error per trial at the checkpoints, the sheets it spent and the
generations at which each trial restarted.

    python bench/cmaes_restarts.py --out /tmp/cma --budget 2400 --population 8 --trials 2 --seed 3
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from optim.cmaes import CMAES, CMAConfig
from optim.evaluate import Evaluator
from sim import SheetSpec, simulate
from sim.fibers import FiberPattern


def run(target, spec, restart_below, args, checkpoints):
    method = CMAES(CMAConfig(fibers_per_face=2, population=args.population, generations=args.max_generations,
                             trials=args.trials, seed=args.seed, restart_below=restart_below))
    evaluator = Evaluator(target, spec)
    started = time.perf_counter()
    state, generations = method.start(evaluator), 1
    curve = [(state.evaluations / args.trials, state.best_errors.tolist())]
    # As evolve does: stop before a generation could pass the budget.
    while state.evaluations + args.trials * args.population <= args.trials * args.budget \
            and generations < args.max_generations:
        state, generations = method.step(state, evaluator), generations + 1
        curve.append((state.evaluations / args.trials, state.best_errors.tolist()))
    at = {b: next((e for sheets, e in curve if sheets >= b), curve[-1][1]) for b in checkpoints}
    return {"restart_below": restart_below, "errors_at": at, "final": state.best_errors.tolist(),
            "sheets_per_trial": state.evaluations / args.trials, "generations": generations,
            "restarts": state.restarts, "wall_s": time.perf_counter() - started}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--budget", type=int, default=2400, help="simulated sheets per trial")
    p.add_argument("--population", type=int, default=8)
    p.add_argument("--trials", type=int, default=2)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--max-generations", type=int, default=1200)
    args = p.parse_args()
    spec = SheetSpec(diameter_voxels=15)
    design = FiberPattern(top=((0, 4, 14, 5), (0, 10, 14, 9)), bottom=((4, 0, 5, 14), (10, 0, 9, 14)))
    target = simulate(design, spec=spec).top[0]
    checkpoints = [b for b in (240, 600, 1200, 2400, 4800, 9600) if b <= args.budget]
    rows = {name: run(target, spec, below, args, checkpoints) for name, below in (("without", 0.0), ("with", 0.25))}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "cmaes_restarts.json").write_text(json.dumps({"settings": vars(args) | {"out": str(args.out)},
                                                               "rows": rows}, indent=1))
    for name, r in rows.items():
        print(f"{name:8s} restarts " + "  ".join(f"{b}: " + ", ".join(f"{e:.2%}" for e in errs)
                                                  for b, errs in r["errors_at"].items())
              + f"  sheets a trial {r['sheets_per_trial']:.0f} in {r['generations']} generations")


if __name__ == "__main__":
    main()
