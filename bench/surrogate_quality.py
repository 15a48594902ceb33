"""How well the search's surrogates predict the settled heights, from how many sheets.

Simulates ``--designs`` random k + k designs (half the paper's uniform draw, half the row/column prior), a
set of reachable targets (random designs' shapes, scored as user targets) and, for ``--parents`` of the
designs, ``--children`` children each with one fiber redrawn. For each feature setting (``--run-lengths``:
``surrogate.RUN_LENGTH``, 0 for unweighted bonds) and each number of sheets fitted to (``--fits``), the plate,
the learned model and their blend are fitted to the first m designs and scored by:

- R² of new designs' heights (the last quarter of the designs, planes removed);
- R² of the children's change from their parent (simulated against predicted);
- the ranking: the Spearman correlation, per target and parent, of the children's simulated and predicted
  errors (a child predicted as its parent's simulated shape plus the model's change), averaged.

Writes OUT/surrogate_quality.json and prints a table.

    python bench/surrogate_quality.py --out OUT --diameter 25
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

from optim import surrogate  # noqa: E402
from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.moves import axis_fiber, prior_design  # noqa: E402
from optim.plate import Blend, PlateModel  # noqa: E402
from optim.surrogate import ShapeModel, bond_features, disc_heights, full_tops  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.metrics import plane_basis, remove_plane, simulation_error  # noqa: E402


def r2(predicted: np.ndarray, actual: np.ndarray) -> float:
    return float(1 - ((predicted - actual) ** 2).sum() / ((actual - actual.mean(axis=0)) ** 2).sum())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--fibers", type=int, default=5, help="per face")
    ap.add_argument("--designs", type=int, default=256)
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--parents", type=int, default=4)
    ap.add_argument("--children", type=int, default=128, help="per parent")
    ap.add_argument("--fits", default="16,48,160")
    ap.add_argument("--run-lengths", default="0,4", help="surrogate.RUN_LENGTH values, bonds")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    n, k = args.diameter, args.fibers
    fits = [int(v) for v in args.fits.split(",")]
    test_from = max(fits)
    if args.designs - test_from < 8:
        raise SystemExit(f"--designs {args.designs} leaves fewer than 8 designs to test on after the largest fit "
                         f"({test_from})")
    spec = SheetSpec(diameter_voxels=n)
    rng = np.random.default_rng(args.seed)
    half = args.designs // 2
    designs = np.concatenate([random_genomes(rng, half, k, n),
                              np.stack([prior_design(rng, k, n) for _ in range(args.designs - half)])])
    designs = designs[rng.permutation(len(designs))]
    candidates = random_genomes(rng, 2 * args.targets, k, n)
    parents = designs[:args.parents]
    children = []
    for parent in parents:
        for _ in range(args.children):
            child = parent.copy()
            face, slot = int(rng.integers(0, 2)), int(rng.integers(0, k))
            child[face, slot] = rng.integers(0, n, size=4) if rng.random() < 0.5 else axis_fiber(rng, n)
            children.append(child)
    children = np.stack(children)
    everything = np.concatenate([designs, candidates, children])
    t0 = time.perf_counter()
    result = simulate([genome_to_pattern(g) for g in everything], spec=spec, device=args.device)
    sim_s = time.perf_counter() - t0
    tops, ok = result.top, result.converged
    d, c = len(designs), len(candidates)
    design_tops, design_ok = tops[:d], ok[:d]
    targets = [t for t, good in zip(tops[d:d + c], ok[d:d + c]) if good][:args.targets]
    child_tops, child_ok = tops[d + c:].reshape(args.parents, args.children, n, n), ok[d + c:]
    if not design_ok[:args.parents].all():
        raise SystemExit("a parent design did not settle; try another --seed")
    basis = plane_basis(n, disc_mask(n))
    y = disc_heights(design_tops)
    flat_y = remove_plane(y, basis)
    rows = []
    for run_length in (float(v) for v in args.run_lengths.split(",")):
        surrogate.RUN_LENGTH = run_length
        x = bond_features(designs, n)
        xc = bond_features(children, n).reshape(args.parents, args.children, -1)
        test = np.flatnonzero(design_ok[test_from:]) + test_from
        for m in fits:
            fit = np.flatnonzero(design_ok[:m])
            plate = PlateModel(x[fit], y[fit], n)
            learned = ShapeModel(x[fit], y[fit])
            models = {"plate": plate, "learned": learned, "blend": Blend(plate, learned, x[fit], y[fit])}
            for name, model in models.items():
                new = r2(remove_plane(model.predict(x[test]), basis), flat_y[test])
                changes, actual, ranks = [], [], []
                for p in range(args.parents):
                    good = child_ok[p * args.children:(p + 1) * args.children]
                    delta = model.predict(xc[p][good]) - model.predict(x[p:p + 1])
                    heights = y[p] + delta
                    changes.append(remove_plane(delta, basis))
                    actual.append(remove_plane(disc_heights(child_tops[p][good]) - y[p], basis))
                    for target in targets:
                        simulated = simulation_error(child_tops[p][good], target, align="plane")
                        predicted = simulation_error(full_tops(heights, n), target, align="plane")
                        ranks.append(spearmanr(simulated, predicted).statistic)
                rows.append({"run_length": run_length, "fit": m, "model": name, "r2_new": new,
                             "r2_change": r2(np.concatenate(changes), np.concatenate(actual)),
                             "ranking": float(np.mean(ranks))})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "surrogate_quality.json").write_text(json.dumps(
        {"device": args.device, "diameter": n, "fibers": k, "designs": args.designs, "seed": args.seed,
         "sheets": len(everything), "sim_s": sim_s, "rows": rows}, indent=1))
    print(f"{'run length':>10} {'model':>8} " + " ".join(f"{'fit ' + str(m):>22}" for m in fits))
    print(f"{'':>10} {'':>8} " + " ".join(f"{'new / change / rank':>22}" for _ in fits))
    for run_length in dict.fromkeys(r["run_length"] for r in rows):
        for name in ("plate", "learned", "blend"):
            cells = [next(r for r in rows if r["run_length"] == run_length and r["fit"] == m and r["model"] == name)
                     for m in fits]
            print(f"{run_length:>10g} {name:>8} " + " ".join(
                f"{r['r2_new']:6.3f} {r['r2_change']:6.3f} {r['ranking']:6.3f}   " for r in cells))
    print(f"{len(everything)} sheets simulated in {sim_s:.0f} s on {args.device}")


if __name__ == "__main__":
    main()
