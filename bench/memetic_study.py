"""Memetic variants over many targets at once: every (variant, target) search shares one simulator batch.

Each search is a ``Memetic`` run with its own config (``--variants``: JSON, name -> MemeticConfig fields)
and target; a generation of every search is proposed, all their sheets are simulated in one batch, and each
search scores its own slice. So a study of 10 targets x 4 variants costs the GPU about as much wall time as
one search. Targets: the paper's named ones (literal Eq. 1) and reachable ones, the settled shapes of random
k + k designs (the paper's uniform draw) from ``--reachable-seed``, scored as user targets (offset and tilt
removed). Writes OUT/memetic_study.json (each search's best error at the ``--checkpoints`` budgets) and
prints the mean per variant and target set.

    python bench/memetic_study.py --out bench/results/mstudy --device cuda --reachable 10 \
        --variants '{"default": {}, "patient": {"patience": 25}}'
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.evaluate import Evaluator, genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.memetic import Memetic, MemeticConfig  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402
from sim.targets import load_target  # noqa: E402


def reachable(count: int, seed: int, k: int, spec: SheetSpec, device: str) -> list[np.ndarray]:
    """The settled tops (n, n) of ``count`` random k + k designs that converged."""
    genomes = random_genomes(np.random.default_rng(seed), 2 * count, k, spec.diameter_voxels)
    result = simulate([genome_to_pattern(g) for g in genomes], spec=spec, device=device)
    return [top for top, ok in zip(result.top, result.converged) if ok][:count]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--budget", type=int, default=2400, help="simulated sheets per search")
    ap.add_argument("--named", default="", help="paper targets, e.g. saddle:5,monkey_saddle:7 (name:fibers)")
    ap.add_argument("--named-seeds", type=int, default=3)
    ap.add_argument("--reachable", type=int, default=10)
    ap.add_argument("--reachable-seed", type=int, default=90210)
    ap.add_argument("--reachable-literal", action="store_true",
                    help="score reachable targets by the literal Eq. 1 (as earlier studies did), not aligned")
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--variants", default='{"default": {}}')
    ap.add_argument("--checkpoints", default="240,1200,2400")
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    relax = RelaxConfig()
    variants = json.loads(args.variants)
    searches = []  # (variant, target label, seed, method, evaluator)
    targets = [(f"reachable{i}", t, 5, "literal" if args.reachable_literal else None, 0) for i, t in
               enumerate(reachable(args.reachable, args.reachable_seed, 5, spec, args.device))]
    for item in filter(None, args.named.split(",")):
        name, k = item.split(":")
        top = load_target(name, spec, relax, args.device)
        targets += [(name, top, int(k), "literal", s) for s in range(args.named_seeds)]
    for vname, fields in variants.items():
        fields = dict(fields)
        only = fields.pop("only", "")  # a variant may run on the targets whose label starts with this only
        for label, target, k, align, seed in targets:
            if not label.startswith(only):
                continue
            config = MemeticConfig(fibers_per_face=k, trials=1, seed=seed, generations=10**6, **fields)
            evaluator = Evaluator(target, spec, relax, args.device, align=None if align else "plane")
            searches.append({"variant": vname, "target": label, "seed": seed, "method": Memetic(config),
                             "evaluator": evaluator, "state": None})
    checkpoints = [int(b) for b in args.checkpoints.split(",")]
    t0 = time.perf_counter()
    timing = {"sim_s": 0.0}  # the simulator's share of the wall; the rest is the searches' own work
    generation = 0
    while True:
        live = [s for s in searches if s["state"] is None or
                s["state"].evaluations + s["method"].new_per_generation <= args.budget]
        if not live:
            break
        batches = []
        for s in live:
            if s["state"] is None:  # start: an empty state whose first proposal is the initial generation
                s["state"] = s["method"].start_state(s["evaluator"])
            batches.append(s["method"].propose(s["state"], s["evaluator"]))
        # Searches may differ in fibers per face, so the batch is built from patterns, not one genome array.
        patterns = [genome_to_pattern(g) for kids in batches for g in kids]
        t1 = time.perf_counter()
        result = simulate(patterns, spec=spec, config=relax, device=args.device)
        timing["sim_s"] += time.perf_counter() - t1
        at = 0
        for s, kids in zip(live, batches):
            part = slice(at, at + len(kids))
            at += len(kids)
            scores = s["evaluator"].score(result.top[part], result.converged[part], result.diverged[part])
            s["method"].absorb(s["state"], scores, spec.diameter_voxels)
        generation += 1
        print(f"generation {generation}: {len(patterns)} sheets, {time.perf_counter() - t0:.0f} s", flush=True)
        if generation % 10 == 0:  # a machine taken back mid-study still leaves the results so far
            write(args, variants, searches, checkpoints, time.perf_counter() - t0, timing)
    rows = write(args, variants, searches, checkpoints, time.perf_counter() - t0, timing)
    wall = time.perf_counter() - t0
    print(f"{'variant':<14} {'targets':<14} " + " ".join(f"{b:>8}" for b in checkpoints))
    for vname in variants:
        for group in ("reachable", *[t for t in dict.fromkeys(r["target"] for r in rows) if "reachable" not in t]):
            sel = [r for r in rows if r["variant"] == vname and r["target"].startswith(group)]
            if sel:
                means = [np.mean([r["error_at"][str(b)] for r in sel]) for b in checkpoints]
                print(f"{vname:<14} {group:<14} " + " ".join(f"{m:8.2%}" for m in means))
    print(f"wall {wall:.0f} s (simulator {timing['sim_s']:.0f} s), {len(searches)} searches")


def write(args, variants, searches, checkpoints, wall, timing) -> list[dict]:
    """OUT/memetic_study.json with each search's best error at the checkpoints reached so far."""
    rows = []
    for s in searches:
        history = s["state"].history
        at = {str(b): min([r["best_error"] for r in history if r["evaluations"] <= b], default=None)
              for b in checkpoints}
        rows.append({"variant": s["variant"], "target": s["target"], "seed": s["seed"], "error_at": at,
                     "best_error": float(s["state"].best_errors[0]), "evaluations": s["state"].evaluations})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "memetic_study.json").write_text(json.dumps(
        {"device": args.device, "budget": args.budget, "diameter": args.diameter, "variants": variants,
         "reachable_seed": args.reachable_seed, "wall_s": wall, **timing, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
