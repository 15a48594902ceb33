"""What a memetic search costs the host per generation, the simulator left out: on a GPU the simulator settles
a generation in a fraction of a second, so this work (the surrogates, the swaps, the combinations, the
screening) sets how fast a search goes.

The sheets come from a stand-in for the simulator, the bending plate of ``optim.plate`` at fixed scales with a
saturating term, so that the search sees shapes like the sheet's (fibers curl it, crossed ones do not add up)
at no cost. The target is the stand-in's shape of the hand saddle. The search's work depends on the shapes
only through which designs it keeps, so its cost per generation is the search's own. Writes host_work.json:
the median and the spread of the host seconds per generation, and the search's end (best error, its design),
which a change that is meant to keep the search bit for bit must leave as it was.

    python bench/host_work.py --diameter 50 --population 48 --generations 20 --out /tmp/host

With --trials T the run has T trials, and with --workers W their host work runs in W worker processes
(``optim.trials``); the host time is then what the main process waits for, shipping the states included.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from optim.evaluate import Evaluator
from optim.memetic import Memetic, MemeticConfig
from optim.plate import bend_basis
from optim.surrogate import bond_features, full_tops
from sim import SheetSpec
from sim.fibers import hand_saddle

SCALE = 2e-3  # metres of height per unit of bond curvature: the plate's fitted scale on the 50-voxel sheet
SATURATION = 0.01  # metres: heights past about this grow more slowly, as the sheet's large deflections do


@lru_cache(maxsize=2)
def plate_weights(n: int) -> np.ndarray:
    """(p, q): the stand-in's heights at the disc's q voxels per unit of the features, a top fiber curling the
    sheet up and a bottom one down."""
    basis = bend_basis(n)
    basis = basis.reshape(-1, basis.shape[-1])
    return np.concatenate([SCALE * basis, -SCALE * basis])


def stand_in(genomes: np.ndarray, n: int) -> np.ndarray:
    """Top heights (M, n, n), metres, of genomes (M, 2, k, 4): the plate's, plus a term that saturates."""
    heights = bond_features(genomes, n) @ plate_weights(n)
    return full_tops(heights + 0.3 * SATURATION * np.tanh(heights / SATURATION), n)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--population", type=int, default=48)
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--fibers", type=int, default=5, help="fibers per face")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="processes for the trials' host work (1: none)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    n = args.diameter
    spec = SheetSpec(diameter_voxels=n)
    hand = hand_saddle(n)
    target = stand_in(np.array([[hand.top, hand.bottom]]), n)[0]
    evaluator = Evaluator(target, spec, align="plane")
    search = Memetic(MemeticConfig(population=args.population, generations=10**6, trials=args.trials,
                                   fibers_per_face=args.fibers, seed=args.seed), workers=args.workers)
    state = search.start_state(evaluator)
    host = []
    converged = np.ones(args.population * args.trials, bool)
    for _ in range(args.generations):
        t0 = time.perf_counter()
        kids = search.propose(state, evaluator)
        t1 = time.perf_counter()
        tops = stand_in(kids, n)
        t2 = time.perf_counter()
        search.absorb(state, evaluator.score(tops, converged[:len(kids)], ~converged[:len(kids)]), n)
        host.append(t1 - t0 + time.perf_counter() - t2)
    search.close()
    result = {"machine": platform.processor() or platform.machine(), "args": {k: str(v) for k, v in vars(args).items()},
              "host_s_median": float(np.median(host)), "host_s_p10_p90": np.percentile(host, [10, 90]).tolist(),
              "host_s": host, "best_error": float(state.best_errors[0]), "sheets": int(state.evaluations),
              "best_design": state.best_genomes[0].tolist(), "best_errors": state.best_errors.tolist(),
              "best_designs": state.best_genomes.tolist()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "host_work.json").write_text(json.dumps(result, indent=1))
    print(f"{n}-voxel sheet, population {args.population}, {args.trials} trial(s), {args.workers} worker(s): host "
          f"{result['host_s_median']:.3f} s a generation (median of {args.generations}); best errors "
          f"{', '.join(f'{e:.4%}' for e in state.best_errors)} after {result['sheets']} sheets")


if __name__ == "__main__":
    main()
