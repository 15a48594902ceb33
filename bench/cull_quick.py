"""The best a cull of part-relaxed candidates could do at the quick settings (bench/NOTES.md, "Culling
part-relaxed candidates"). A cull would relax ``factor`` times the population a generation part-way and settle
only the population that rank best there. Here every candidate is settled, and the best by the search's own
ranking score are kept: a perfect partial screen, which no partial relaxation beats. Only the kept sheets
reach the search and count; the others cost time.

    python bench/cull_quick.py --factor 2 --out DIR [--generations 15] [--targets 6] [--seed 0]

--factor 1 is the quick run itself. DIR/cull_quick_f{factor}.json holds each target's best error by generation;
the last line is the mean by generation.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memetic_study import reachable  # noqa: E402

from optim.evaluate import Evaluator, Scores  # noqa: E402
from optim.memetic import Memetic  # noqa: E402
from optim.methods import make_method  # noqa: E402
from sim import SheetSpec  # noqa: E402


class Culled(Memetic):
    """The memetic search drawing ``factor`` x population candidates a generation and absorbing the population
    of them that rank best once settled (one trial)."""

    def __init__(self, config, factor: int):
        super().__init__(replace(config, population=config.population * factor))
        self.small = config

    def _needs(self) -> int:  # the surrogate screens after one generation of kept sheets, as in the search
        return self.small.population * (2 if self.small.surrogate == "learned" else 1)

    def absorb(self, state, scores, n):
        kids, parents, moves, features = state.pending[0]
        ranks = self._ranks(scores.errors, scores.curvature() if self.small.curvature > 0 else None)
        pick = np.sort(np.argsort(ranks, kind="stable")[:self.small.population])
        state.pending = [(kids[pick], [parents[i] for i in pick], [moves[i] for i in pick],
                          None if features is None else features[pick])]
        kept = Scores(scores.errors[pick], scores.tops[pick], scores.converged[pick], scores.diverged[pick],
                      scores.target)
        big, self.config = self.config, self.small
        try:
            return super().absorb(state, kept, n)
        finally:
            self.config = big


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--factor", type=int, default=2, help="candidates settled per sheet kept (1: the quick run)")
    ap.add_argument("--generations", type=int, default=15)
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--target-seed", type=int, default=4242)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.factor < 1 or args.generations < 1:
        ap.error("--factor and --generations are positive whole numbers")
    spec = SheetSpec(diameter_voxels=25)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, top in enumerate(reachable(args.targets, args.target_seed, 5, spec, "cpu")):
        method = make_method("memetic", fibers_per_face=5, population=16, generations=args.generations, trials=1,
                             seed=args.seed)
        if args.factor > 1:
            method = Culled(method.config, args.factor)
        evaluator = Evaluator(top, spec, align="plane")  # as evolve scores an .npy target
        t0 = time.perf_counter()
        state = method.start(evaluator)
        curve = [float(state.best_errors[0])]
        for _ in range(args.generations - 1):
            state = method.step(state, evaluator)
            curve.append(float(state.best_errors[0]))
        rows.append({"target": i, "curve": curve, "kept": state.evaluations, "settled": evaluator.evaluations,
                     "wall_s": time.perf_counter() - t0})
        print(f"reachable{i}: {curve[-1]:.2%} after {state.evaluations} kept of {evaluator.evaluations} settled, "
              f"{rows[-1]['wall_s']:.0f} s", flush=True)
        (args.out / f"cull_quick_f{args.factor}.json").write_text(json.dumps({"args": vars(args) | {
            "out": str(args.out)}, "rows": rows}, indent=1))
    mean = np.mean([r["curve"] for r in rows], axis=0)
    print("mean best error by generation: " + " ".join(f"{100 * x:.2f}" for x in mean))


if __name__ == "__main__":
    main()
