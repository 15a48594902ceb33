"""A mask net's maps as a move of the memetic search: a pool design with one fiber replaced by a line the maps
ask for (a study; not in the product).

The decodes of a mask net share two to three times as many fiber voxels with a reachable target's true design
as the search's best designs do, yet score worse ("An inverse model lands near the true design"): the last
fibers are what they get wrong. Here the maps also steer the search after its first generation: each
generation, ``--share`` of the population is a pool design (rank-biased) with one fiber on one face replaced
by one of the ``--top`` catalog lines that cover the most of the maps' uncovered probability above the
decode's threshold, given the face's other fibers. These children are simulated whatever the screen says.

    python bench/mask_moves.py --masks masks_seed0.pt --diameter 15 --reachable 6 --reachable-seed 5 \
        --budget 480 --out OUT/mm --shares 0,0.125,0.25
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable  # noqa: E402

import optim.lockstep as lockstep  # noqa: E402
from optim.masks import THRESHOLDS, line_catalog, load_masks  # noqa: E402
from optim.memetic import GIVEN, MOVED, Memetic, MemeticConfig, design_key  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402

PRIORS: dict[int, tuple[np.ndarray, float, int]] = {}  # id of a search's initial designs -> (maps, share, top)


class MaskMemetic(Memetic):
    def __init__(self, config, initial=None, **kw):
        super().__init__(config, initial=initial, **kw)
        self.prob, self.share, self.top = PRIORS[id(initial)]

    def _children(self, t, state, evaluator, count, model=None):
        kids, parents, moves, kinds = super()._children(t, state, evaluator, count, model)
        m = int(round(self.share * self.config.population))
        pool = state.pool[t]
        if m == 0 or len(pool) == 0:
            return kids, parents, moves, kinds
        n, rng, memo = evaluator.spec.diameter_voxels, state.rngs[t], state.memo[t]
        fibers, masks = line_catalog(n)
        disc = disc_mask(n).ravel()
        order = np.argsort(state.pool_errors[t], kind="stable")
        moved = np.flatnonzero(kinds == MOVED)[::-1]  # the rank-biased moved children are the last drawn
        seen = {design_key(k, n) for k in kids}
        made = 0
        for _ in range(20 * m):
            if made >= min(m, len(moved)):
                break
            parent = int(order[int(len(order) * rng.random() ** 2)])
            child = pool[parent].copy()
            face, slot = int(rng.integers(0, 2)), int(rng.integers(0, child.shape[1]))
            covered = np.zeros(n * n, bool)
            for f, fiber in enumerate(child[face]):
                if f != slot:
                    covered |= fiber_mask(fiber, n).ravel() & disc
            gain = masks @ np.where(covered, 0.0, self.prob[face] - THRESHOLDS[0])
            best = np.argsort(-gain, kind="stable")[:self.top]
            child[face, slot] = fibers[best[int(rng.integers(0, len(best)))]]
            key = design_key(child, n)
            if key in memo or key in seen:
                continue
            seen.add(key)
            i = moved[made]
            kids[i], parents[i], moves[i], kinds[i] = child, parent, [], GIVEN
            made += 1
        return kids, parents, moves, kinds


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--masks", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=15)
    ap.add_argument("--reachable", type=int, default=6)
    ap.add_argument("--reachable-seed", type=int, default=5)
    ap.add_argument("--budget", type=int, default=480)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--decodes", type=int, default=8)
    ap.add_argument("--shares", default="0,0.125,0.25")
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--literal", action="store_true", help="score with Eq. 1 as it stands (default: as user targets)")
    args = ap.parse_args()
    spec, relax = SheetSpec(diameter_voxels=args.diameter), RelaxConfig()
    designer = load_masks(args.masks)
    disc = disc_mask(args.diameter)
    targets = reachable(args.reachable, args.reachable_seed, 5, spec, args.device)
    masked = [np.where(disc, target, np.nan) for target in targets]
    decodes = [designer.designs(m, args.decodes, 0) for m in masked]
    maps = [designer.probabilities(m[None])[0] for m in masked]
    searches = []
    for share in [float(s) for s in args.shares.split(",")]:
        for i, target in enumerate(targets):
            initial = decodes[i].copy()  # an array of its own, by which the search finds its maps and share
            PRIORS[id(initial)] = (maps[i], share, args.top)
            searches.append({"share": share, "target": i, "budget": args.budget, "top": target,
                             "align": None if args.literal else "plane",
                             "config": MemeticConfig(fibers_per_face=5, trials=1, seed=0, generations=10**6,
                                                     population=args.population), "initial": initial})
    # In this process: worker processes would build the plain Memetic.
    lockstep.Memetic = lambda config, initial=None: MaskMemetic(config, initial=initial)
    groups = lockstep.start_groups(searches, 1, args.diameter, None)
    t0, timing = time.perf_counter(), {"sim_s": 0.0}
    while (sheets := lockstep.generation(groups, args.diameter, args.device, timing, relax)) is not None:
        print(f"{sheets} sheets, {time.perf_counter() - t0:.0f} s", flush=True)
    results = lockstep.call_all(groups, "results")
    rows = [{"share": s["share"], "target": s["target"], "best_error": best, "best_genome": genome,
             "curve": [[h["evaluations"], h["best_error"]] for h in history]}
            for s, (history, best, _, genome) in zip(searches, [r for part in results for r in part])]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mask_moves.json").write_text(json.dumps(rows, indent=1))
    for share in dict.fromkeys(r["share"] for r in rows):
        errs = [r["best_error"] for r in rows if r["share"] == share]
        print(f"share {share:.3f}: mean {np.mean(errs):.2%}  " + " ".join(f"{e:.2%}" for e in errs))


if __name__ == "__main__":
    main()
