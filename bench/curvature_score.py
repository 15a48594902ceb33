"""Would the search pick better basins if it ranked sheets by curvature instead of heights?

A fiber bends the sheet where it lies, so a design with most of the true fibers should miss the target's
second derivatives less than its heights, which integrate every fiber's miss over the whole disc. Two
parts, on reachable targets (the settled shapes of random k + k designs, scored as user targets):

1. ``--part rank``: the true design with m of its 2k fibers redrawn (20 each for m = 1, 2, 3, 5, 7, 10):
   the Spearman correlation of each score with the share of fiber voxels shared with the true design.
2. ``--part search``: the default memetic search ranking its sheets by the height error (h,
   ``MemeticConfig.curvature`` = 0), their geometric mean (hc, 0.5, the default) or the curvature error
   alone (c, 1); every run reports the best height error it simulated.

The curvature error is ``optim.evaluate.curvature_errors``. Writes OUT/curvature_score.json.

    python bench/curvature_score.py --out OUT --diameter 15 --reachable-seeds 5,11 --search-seeds 0,1
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.evaluate import Evaluator, curvature_errors, genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.memetic import Memetic, MemeticConfig  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def reachable(count: int, seed: int, k: int, spec: SheetSpec):
    """(designs, tops) of ``count`` random k + k designs that converged, the paper's uniform draw."""
    genomes = random_genomes(np.random.default_rng(seed), 2 * count, k, spec.diameter_voxels)
    result = simulate([genome_to_pattern(g) for g in genomes], spec=spec)
    ok = np.flatnonzero(result.converged)[:count]
    disc = disc_mask(spec.diameter_voxels)
    return genomes[ok], [np.where(disc, t, np.nan) for t in result.top[ok]]


def shared(genome, true, n) -> float:
    """The mean over faces of the Jaccard index of the two designs' fiber voxels."""
    disc = disc_mask(n)
    out = []
    for face in range(2):
        a = np.any([fiber_mask(f, n) for f in genome[face]], axis=0) & disc
        b = np.any([fiber_mask(f, n) for f in true[face]], axis=0) & disc
        out.append((a & b).sum() / max((a | b).sum(), 1))
    return float(np.mean(out))


WEIGHTS = {"h": 0.0, "hc": 0.5, "c": 1.0}


def rank_part(designs, targets, spec, rng) -> list[dict]:
    n, k = spec.diameter_voxels, designs.shape[2]
    rows = []
    for true, target in zip(designs, targets):
        kids = []
        for m in (1, 2, 3, 5, 7, 10):
            for _ in range(20):
                kid = true.copy()
                for slot in rng.choice(2 * k, m, replace=False):
                    kid[slot // k, slot % k] = rng.integers(0, n, 4)
                kids.append(kid)
        result = simulate([genome_to_pattern(g) for g in kids], spec=spec)
        ok = ~result.diverged
        share = np.array([shared(g, true, n) for g in kids])[ok]
        scores = Evaluator(target, spec, align="plane").score(result.top[ok], result.converged[ok],
                                                               result.diverged[ok])
        row = {kind: float(spearmanr(errors, share).correlation)
               for kind, errors in (("h", scores.errors), ("c", curvature_errors(result.top[ok], target)))}
        rows.append(row)
        print("rank", row, flush=True)
    return rows


def search_part(targets, spec, kinds, seeds, budget, population) -> list[dict]:
    rows = []
    for seed in seeds:
        for kind in kinds:
            for i, target in enumerate(targets):
                evaluator = Evaluator(target, spec, align="plane")
                search = Memetic(MemeticConfig(population=population, generations=10**6, seed=seed, trials=1,
                                               curvature=WEIGHTS[kind]))
                state = search.start_state(evaluator)
                while state.evaluations + search.new_per_generation <= budget:
                    state = search.step(state, evaluator)
                at = {b: min(r["best_error"] for r in state.history if r["evaluations"] <= b)
                      for b in (budget // 3, 2 * budget // 3, budget)}
                rows.append({"score": kind, "seed": seed, "target": i, "error_at": at})
                print("search", kind, seed, i, {b: round(100 * e, 2) for b, e in at.items()}, flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--diameter", type=int, default=15)
    ap.add_argument("--reachable", type=int, default=6, help="targets per reachable seed")
    ap.add_argument("--reachable-seeds", default="5,11")
    ap.add_argument("--search-seeds", default="0,1")
    ap.add_argument("--scores", default="h,hc")
    ap.add_argument("--budget", type=int, default=480)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--part", choices=("rank", "search", "both"), default="both")
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    t0 = time.perf_counter()
    out = {"args": {k: str(v) for k, v in vars(args).items()}, "rank": [], "search": []}
    for rseed in (int(s) for s in args.reachable_seeds.split(",")):
        designs, targets = reachable(args.reachable, rseed, 5, spec)
        if args.part in ("rank", "both"):
            out["rank"] += [dict(r, reachable_seed=rseed) for r in
                            rank_part(designs, targets, spec, np.random.default_rng(rseed))]
        if args.part in ("search", "both"):
            out["search"] += [dict(r, reachable_seed=rseed) for r in
                              search_part(targets, spec, args.scores.split(","),
                                          [int(s) for s in args.search_seeds.split(",")], args.budget,
                                          args.population)]
    out["wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "curvature_score.json").write_text(json.dumps(out, indent=1))
    for kind in ("h", "c"):
        got = [r[kind] for r in out["rank"]]
        if got:
            print(f"rank {kind}: Spearman with the shared voxels, mean {np.mean(got):+.2f} over {len(got)} targets")
    for kind in args.scores.split(","):
        rows = [r for r in out["search"] if r["score"] == kind]
        if rows:
            means = {b: 100 * np.mean([r["error_at"][b] for r in rows]) for b in rows[0]["error_at"]}
            print(f"search {kind}: " + ", ".join(f"{e:.2f} % at {b}" for b, e in means.items())
                  + f" ({len(rows)} searches)")


if __name__ == "__main__":
    main()
