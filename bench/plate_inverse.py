"""Can the search's bending-plate surrogate find a reachable target's design if the true fibers are offered?

The memetic search lays whole designs with the surrogate (``swaps.designed``: fiber by fiber from a
catalog, least predicted L1 miss first). Its catalog is a random sample of lines, so a reachable target's
own fibers are almost never in it. This asks whether that is what keeps those designs from the target: for
each reachable target (the settled shape of a random k + k design, ``memetic_study.reachable_designs``),
a plate (``plate.PlateModel``) fitted to random sheets lays a design from (a) a catalog as the search draws
it, (b) the same catalog with the target's own 2k fibers added, (c) the target's own fibers alone; all are
simulated and scored as user targets (offset and tilt removed). It also gives the plate's own predicted
miss of the laid design (b) and of the true design: if the plate scores the true design worse than what it
lays, the plate, not the catalog, is the limit. Writes OUT/plate_inverse.json.

    python bench/plate_inverse.py --diameter 25 --targets 6 --out /tmp/inverse
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import Evaluator, genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.moves import inert_fiber, prior_design  # noqa: E402
from optim.plate import PlateModel  # noqa: E402
from optim.surrogate import bond_features, fiber_features  # noqa: E402
from optim.swaps import SWAP_FIBERS, designed, fiber_effects, flattener, output_voxels, swap_catalog  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--target-seed", type=int, default=4242)
    ap.add_argument("--fit-sheets", type=int, default=64, help="random sheets the plate's scales are fitted to")
    ap.add_argument("--fibers", type=int, default=5, help="fibers per face")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    n, k = args.diameter, args.fibers
    spec, rng = SheetSpec(diameter_voxels=n), np.random.default_rng(args.seed)
    disc, outputs = disc_mask(n), output_voxels(n)
    genomes, tops = reachable_designs(args.targets, args.target_seed, k, spec, args.device)
    # The search's fresh designs are half the paper's uniform draw and half rows and columns; so is the fit.
    half = args.fit_sheets // 2
    fit = np.concatenate([random_genomes(rng, half, k, n),
                          np.stack([prior_design(rng, k, n) for _ in range(args.fit_sheets - half)])])
    fitted = simulate([genome_to_pattern(g) for g in fit], spec=spec, device=args.device)
    ok = fitted.converged
    model = PlateModel(bond_features(fit[ok], n), fitted.top[ok][:, disc], n)
    empty = np.tile(inert_fiber(n), (2, k, 1))
    bare = model.predict(bond_features(empty[None], n))[0]
    rows = []
    for i, (true, target) in enumerate(zip(genomes, tops)):
        evaluator = Evaluator(target, spec, device=args.device, align="plane")
        flatten = flattener(evaluator, outputs)
        residual = flatten(bare[outputs] - target[disc][outputs])
        catalog = swap_catalog(np.random.default_rng([args.seed, i]), n, SWAP_FIBERS)
        own = true.reshape(-1, 4)
        laid = {}
        for name, fibers in (("catalog", catalog), ("catalog_and_true", np.concatenate([catalog, own])),
                             ("true_only", np.concatenate([[inert_fiber(n)], own]))):
            laid[name] = designed(empty, residual, fibers, fiber_effects(model, fiber_features(fibers, n), outputs,
                                                                         flatten))
        designs = np.stack([*laid.values(), true])
        errors = evaluator(designs).errors
        predicted = np.abs(flatten(model.predict(bond_features(designs, n))[:, outputs]
                                   - target[disc][outputs])).mean(axis=1)
        used = sum(bool((laid["catalog_and_true"][f] == fiber).all(axis=1).any())
                   for f in range(2) for fiber in true[f])
        rows.append({"target": i, "errors": dict(zip([*laid, "true"], errors.tolist())),
                     "plate_miss_m": dict(zip([*laid, "true"], predicted.tolist())), "true_fibers_laid": used})
        print(f"target {i}: " + ", ".join(f"{name} {e * 100:.2f} %" for name, e in rows[-1]["errors"].items())
              + f"; true fibers laid {used} of {2 * k}", flush=True)
    mean = {name: float(np.mean([r["errors"][name] for r in rows])) for name in rows[0]["errors"]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "plate_inverse.json").write_text(json.dumps({
        "diameter": n, "fibers_per_face": k, "target_seed": args.target_seed, "fit_sheets": int(ok.sum()),
        "scales": model.scales.tolist(), "machine": platform.processor() or platform.machine(),
        "device": args.device, "rows": rows, "mean_error": mean}, indent=1))
    print("mean error: " + ", ".join(f"{name} {e * 100:.2f} %" for name, e in mean.items()))


if __name__ == "__main__":
    main()
