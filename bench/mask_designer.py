"""The mask net (``optim.masks``) as a designer, measured outside ``train``: its one-shot decode and the
memetic refinement it starts, on the held-out set or on reachable targets.

The net reads a target and gives, per face, each voxel's chance of carrying a fiber; lines decoded from
those maps (a few thresholds, then noisy decodes) fill half of the first generation of a short memetic
search, the rest its own fresh designs. Here it trains on demonstrations simulated (or cached in --work) for
the study alone, so its data can be larger than a ``train --imitation`` run's.

    python bench/mask_designer.py --out OUT --work WORK --diameter 15 --demos 4096,8192 --epochs 30 --eval held

Writes OUT/mask_designer.json: the training losses and, per target, the first decode's error (one shot,
one sheet) and the refinement's best error at each of its generations (the decodes among its sheets).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable  # noqa: E402

from envs.held_out import held_out_set  # noqa: E402
from optim.evaluate import Evaluator  # noqa: E402
from optim.imitation import demonstrations  # noqa: E402
from optim.masks import MaskConfig, train_masks  # noqa: E402
from optim.memetic import Memetic, MemeticConfig  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--diameter", type=int, default=15)
    ap.add_argument("--demos", default="4096", help="random designs to simulate, per seed: e.g. 4096,8192")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--eval", choices=("held", "reachable"), default="held",
                    help="the fixed held-out set (refined with 100 sheets, population 20, as `design --refine "
                         "100`) or 6 reachable targets of seed 5 (160 and 480 sheets, population 16)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--search-seed", type=int, default=0, help="the refinement's seed (the net's is 0)")
    ap.add_argument("--work", type=Path, help="a folder that keeps the simulated demonstrations for the next run")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    th.set_num_threads(2)
    k, spec, relax = 5, SheetSpec(diameter_voxels=args.diameter), RelaxConfig()
    n = spec.diameter_voxels
    t0 = time.perf_counter()
    parts = []
    for seed, count in enumerate(int(c) for c in args.demos.split(",")):
        cached = args.work / f"demos_d{n}_seed{seed}_{count}.npz" if args.work else None
        if cached is not None and cached.exists():
            with np.load(cached) as saved:
                parts.append((saved["targets"], saved["genomes"]))
            continue
        parts.append(demonstrations(count, k, spec, relax, args.device, seed))
        if cached is not None:
            args.work.mkdir(parents=True, exist_ok=True)
            np.savez(cached, targets=parts[-1][0], genomes=parts[-1][1])
    tops, genomes = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    demos_s = time.perf_counter() - t0
    designer = train_masks(tops, genomes, MaskConfig(epochs=args.epochs), seed=0, device=args.device)
    history = designer.info["epochs"]
    train_s = time.perf_counter() - t0 - demos_s
    if args.eval == "held":
        held = held_out_set(spec, relax=relax, device=args.device)
        targets, names, budgets, population = [h.heights for h in held], [h.name for h in held], (100,), 20
    else:
        targets = reachable(6, 5, k, spec, args.device)
        names, budgets, population = [f"reachable{i}" for i in range(len(targets))], (160, 480), 16
    rows = []
    for t, (name, target) in enumerate(zip(names, targets)):
        starts = designer.designs(target, population // 2, seed=t)
        one = Evaluator(target, spec, relax, args.device, align="plane")(starts[:1])
        row = {"target": name, "one_shot": float(one.errors[0])}
        for budget in budgets:
            config = MemeticConfig(fibers_per_face=k, population=population, generations=-(-budget // population),
                                   trials=1, seed=args.search_seed)
            search, evaluator = Memetic(config, initial=starts), Evaluator(target, spec, relax, args.device,
                                                                           align="plane")
            state, curve = search.start(evaluator), {}
            curve[state.evaluations] = float(state.best_errors[0])
            while state.evaluations < budget:
                state = search.step(state, evaluator)
                curve[state.evaluations] = float(state.best_errors[0])
            row[f"refine_{budget}"], row[f"curve_{budget}"] = float(state.best_errors[0]), curve
        rows.append(row)
        print(name, {key: f"{v:.2%}" for key, v in row.items() if isinstance(v, float)}, flush=True)
    summary = {"one_shot": float(np.mean([r["one_shot"] for r in rows])),
               **{f"refine_{b}": float(np.mean([r[f"refine_{b}"] for r in rows])) for b in budgets}}
    (args.out / "mask_designer.json").write_text(json.dumps(
        {"diameter": n, "demos": args.demos, "search_seed": args.search_seed, "kept": len(tops), "epochs": args.epochs,
         "eval": args.eval,
         "demos_s": demos_s, "train_s": train_s, "history": history, "rows": rows, "mean": summary}, indent=1))
    print("mean", {key: f"{v:.2%}" for key, v in summary.items()})


if __name__ == "__main__":
    main()
