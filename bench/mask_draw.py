"""The mask net's training draw: the training distribution's random designs (half row or column chords, half
uniform endpoints; ``envs.targets.random_designs``, what ``fibersheet masks`` trains on) against the paper's
uniform draw alone (``optim.ga.random_genomes``), the draw the reachable targets come from.

Both nets see the same number of simulated sheets (those that settle with relief are kept, as in
``optim.imitation.demonstrations``) and the same training settings and seed. Each then starts the default
search on the reachable targets of ``memetic_study.py`` (the literal Eq. 1), beside the search from scratch,
one study per net, on the same targets and search seeds.

    python bench/mask_draw.py --out OUT [--diameter 25] [--sheets 2048] [--budget 240 --population 16]
        [--draws uniform]   # one net alone (with mixed: the search from scratch too)

Writes OUT/mask_draw.json (the nets' cards, each first generation's decodes alone, and the studies' means) and
OUT/<draw>/memetic_study.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memetic_study import reachable  # noqa: E402

from envs.targets import settled_shapes  # noqa: E402
from optim.evaluate import Evaluator, genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.imitation import demonstrations  # noqa: E402
from optim.masks import MaskConfig, train_masks  # noqa: E402
from optim.methods import MASKS_SEARCH  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def uniform_demonstrations(count: int, k: int, spec: SheetSpec, relax: RelaxConfig, device: str, seed: int,
                           min_relief: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """As ``optim.imitation.demonstrations``, with every fiber's endpoints uniform (the paper's draw)."""
    genomes = random_genomes(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(29,))), count, k,
                             spec.diameter_voxels)
    tops, kept = settled_shapes([genome_to_pattern(g) for g in genomes], spec, relax, device, min_relief)
    return tops.astype(np.float32), genomes[kept]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--sheets", type=int, default=2048, help="simulated demonstration sheets per net")
    ap.add_argument("--epochs", type=int, default=None, help="default: fibersheet masks' (by its gradient steps)")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--reachable", type=int, default=6)
    ap.add_argument("--reachable-seed", type=int, default=4242)
    ap.add_argument("--budget", type=int, default=240)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--decodes", type=int, default=8)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--draws", default="mixed,uniform", help="the nets to train, comma-separated")
    args = ap.parse_args()
    spec, relax, k = SheetSpec(diameter_voxels=args.diameter), RelaxConfig(), 5
    args.out.mkdir(parents=True, exist_ok=True)
    targets = reachable(args.reachable, args.reachable_seed, k, spec, args.device)
    disc = disc_mask(args.diameter)
    summary = {"settings": {key: (str(v) if isinstance(v, Path) else v) for key, v in vars(args).items()},
               "nets": {}}
    draws = args.draws.split(",")
    if set(draws) - {"mixed", "uniform"}:
        ap.error(f"--draws takes mixed and/or uniform, got {args.draws!r}")
    for draw in draws:
        t0 = time.perf_counter()
        if draw == "mixed":
            tops, genomes = demonstrations(args.sheets, k, spec, relax, args.device, 0, progress=False)
        else:
            tops, genomes = uniform_demonstrations(args.sheets, k, spec, relax, args.device, 0)
        t1 = time.perf_counter()
        net = args.out / f"masks_{draw}.pt"
        designer = train_masks(tops, genomes, MaskConfig(epochs=args.epochs, batch=args.batch), seed=0,
                               checkpoint=net, progress=False)
        t2 = time.perf_counter()
        first = [float(Evaluator(t, spec, device=args.device, align=None)(
            designer.designs(np.where(disc, t, np.nan), args.decodes, 0)).errors.min()) for t in targets]
        summary["nets"][draw] = {"kept": len(tops), "demonstrations_s": t1 - t0, "train_s": t2 - t1,
                                 "validation_loss": designer.info["epochs"][-1]["validation_loss"],
                                 "decodes_alone": first, "decodes_alone_mean": float(np.mean(first))}
        print(f"{draw}: {len(tops)} kept, {t1 - t0:.0f} + {t2 - t1:.0f} s, best of {args.decodes} decodes "
              f"{np.mean(first):.2%}", flush=True)
        variants = {draw: {"population": args.population, **MASKS_SEARCH}}  # as evolve --masks searches
        if draw == "mixed":
            variants["scratch"] = {"population": args.population, "decodes": 0}
        subprocess.run([sys.executable, str(Path(__file__).with_name("memetic_study.py")), "--out",
                        str(args.out / draw), "--device", args.device, "--named", "", "--diameter",
                        str(args.diameter), "--reachable", str(args.reachable), "--reachable-seed",
                        str(args.reachable_seed), "--reachable-literal", "--budget", str(args.budget),
                        "--checkpoints", f"{args.budget // 2},{args.budget}", "--workers", str(args.workers),
                        "--masks", str(net), "--decodes", str(args.decodes), "--variants", json.dumps(variants)],
                       check=True)
        rows = json.loads((args.out / draw / "memetic_study.json").read_text())["rows"]
        for name in variants:
            errors = [r["best_error"] for r in rows if r["variant"] == name]
            summary[name] = {"errors": errors, "mean": float(np.mean(errors))}
        (args.out / "mask_draw.json").write_text(json.dumps(summary, indent=1))
    print(f"{'start':<10} {'mean at ' + str(args.budget):>14}")
    for name in [d for d in ("scratch", "mixed", "uniform") if d in summary]:
        print(f"{name:<10} {summary[name]['mean']:14.2%}")


if __name__ == "__main__":
    main()
