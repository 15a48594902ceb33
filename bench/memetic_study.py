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
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.inverse import RESTARTS, SWAPS, MaskStarts  # noqa: E402
from optim.lockstep import call_all, generation, start_groups, worker_count  # noqa: E402
from optim.memetic import MemeticConfig  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402
from sim.targets import load_target  # noqa: E402


def reachable_designs(count: int, seed: int, k: int, spec: SheetSpec, device: str) -> tuple[np.ndarray, np.ndarray]:
    """(genomes (count, 2, k, 4), settled tops (count, n, n)) of the first ``count`` of 2 x count random
    k + k designs (the paper's uniform draw) that converged."""
    genomes = random_genomes(np.random.default_rng(seed), 2 * count, k, spec.diameter_voxels)
    result = simulate([genome_to_pattern(g) for g in genomes], spec=spec, device=device)
    ok = np.flatnonzero(result.converged)[:count]
    return genomes[ok], result.top[ok]


def reachable(count: int, seed: int, k: int, spec: SheetSpec, device: str) -> list[np.ndarray]:
    """The settled tops (n, n) of ``count`` random k + k designs that converged."""
    return list(reachable_designs(count, seed, k, spec, device)[1])


def decode_start(job) -> tuple:
    """(initial, later) of one search's mask start (``MaskStarts.designs``); job: (search, MaskStarts,
    target)."""
    _, starts, target = job
    return starts.designs(target)


def one_thread():
    import torch

    torch.set_num_threads(1)  # one decode a process: the processes share the cores


def decode_all(pending: list, workers: int) -> list:
    """The mask starts of ``pending``, in order, over ``workers`` processes (the fit's line search is Python,
    about 0.2 s a design on the paper's sheet, so 48 designs a search add up)."""
    if workers <= 1:
        return [decode_start(job) for job in pending]
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    # A fresh MaskStarts a job, without the net it has read (a local class, so not picklable): each worker
    # process reads the net itself.
    jobs = [(i, replace(starts), target) for i, starts, target in pending]
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=one_thread) as pool:
        return list(pool.map(decode_start, jobs))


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
    ap.add_argument("--run-length", type=float, default=None,
                    help="bonds: the features' run length for every search (surrogate.RUN_LENGTH; 0: unweighted)")
    ap.add_argument("--masks", type=Path, help="a mask net (masks_seed{s}.pt, from train --imitation) whose decodes "
                                             "start the searches, --decodes of them in each first generation")
    ap.add_argument("--also", type=Path, nargs="*", default=[],
                    help="more mask nets for the sheet, read with --masks as one ensemble by a variant's "
                         "\"ensemble\": true")
    ap.add_argument("--decodes", type=int, default=8,
                    help="the mask net's decodes a search starts from (a variant's own: \"decodes\"; 0: none)")
    ap.add_argument("--workers", type=int, default=-1,
                    help="processes for the searches' own work (default: the cores less two; 0 or 1: in-process)")
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    relax = RelaxConfig()
    variants = json.loads(args.variants)
    searches = []  # {"variant", "target" (its label), "seed", "config", "budget", "top", "align"}
    made = reachable(args.reachable, args.reachable_seed, 5, spec, args.device) if args.reachable else []
    targets = [(f"reachable{i}", t, 5, "literal" if args.reachable_literal else None, 0) for i, t in enumerate(made)]
    named = [item.split(":") for item in filter(None, args.named.split(","))]
    names = [name for name, _ in named]
    for name, k in named:
        top = load_target(name, spec, relax, args.device)
        # One name with several fiber counts (monkey_saddle:7,monkey_saddle:10) gets the count in its label.
        label = f"{name}-k{k}" if names.count(name) > 1 else name
        targets += [(label, top, int(k), "literal", s) for s in range(args.named_seeds)]
    nets = {}  # (decodes, restarts, fit, symmetric, ensemble, swaps) -> MaskStarts, so that the net is read once
    pending = []  # (search, MaskStarts, target): the mask starts still to decode
    for vname, fields in variants.items():
        fields = dict(fields)
        only = fields.pop("only", "")  # a variant may run on the targets whose label starts with this only,
        seeds = fields.pop("seeds", args.named_seeds)  # on fewer seeds of the named targets,
        budget = fields.pop("budget", args.budget)  # and with a budget of its own;
        offset = fields.pop("seed", 0)  # its seeds start here (the search's spread over seeds, same targets)
        decodes = fields.pop("decodes", args.decodes if args.masks else 0)  # and its own mask start (0: none)
        restarts = fields.pop("restarts", RESTARTS)  # with decodes leading that many restarts (0: none)
        fit = fields.pop("fit_lines", None)  # and the decodes fitted off the catalog's lattice (None: by n)
        symmetric = fields.pop("symmetric", True)  # and decoded from the symmetric images' maps
        together = fields.pop("ensemble", False)  # and read from every net given, or the first alone
        swaps = fields.pop("swaps", SWAPS)  # and each fitted decode's fibers swapped (masks.swap_face; 0: not)
        if together and not args.also:
            raise SystemExit(f"error: variant {vname} asks for an ensemble without --also")
        also = tuple(args.also) if together else ()
        if decodes and args.masks is None:
            raise SystemExit(f"error: variant {vname} asks for {decodes} decodes without --masks")
        starts = (nets.setdefault((decodes, restarts, fit, symmetric, also, swaps), MaskStarts(
            args.masks, decodes, 0, restarts, fit_lines=fit, symmetric=symmetric, also=also, swaps=swaps))
                  if decodes else None)
        for label, target, k, align, seed in targets:
            if not label.startswith(only) or seed >= seeds:
                continue
            config = MemeticConfig(fibers_per_face=k, trials=1, seed=offset + seed, generations=10**6, **fields)
            initial = later = None
            if starts is not None:
                try:
                    starts.check(args.diameter, int(k), config.population)
                except ValueError as exc:
                    raise SystemExit(f"error: {label}: {exc}") from None
                pending.append((len(searches), starts, target))
            searches.append({"variant": vname, "target": label, "seed": offset + seed, "config": config,
                             "decodes": decodes, "budget": budget, "top": target,
                             "align": None if align else "plane", "initial": initial,
                             "later": later, "restart_decodes": restarts if decodes else 0})
    t_decode = time.perf_counter()
    for (i, _, _), (initial, later) in zip(pending, decode_all(pending, worker_count(args.workers, len(pending)))):
        searches[i]["initial"], searches[i]["later"] = initial, later
    if pending:
        print(f"decoded {len(pending)} mask starts in {time.perf_counter() - t_decode:.0f} s", flush=True)
    checkpoints = [int(b) for b in args.checkpoints.split(",")]
    groups = start_groups(searches, worker_count(args.workers, len(searches)), spec.diameter_voxels, args.run_length)
    t0 = time.perf_counter()
    timing = {"sim_s": 0.0}  # the simulator's share of the wall; the rest is the searches' own work
    generation_count = 0
    while (sheets := generation(groups, spec.diameter_voxels, args.device, timing, relax)) is not None:
        generation_count += 1
        print(f"generation {generation_count}: {sheets} sheets, {time.perf_counter() - t0:.0f} s", flush=True)
        if generation_count % 5 == 0:  # a machine taken back mid-study still leaves the results so far
            write(args, variants, searches, groups, checkpoints, time.perf_counter() - t0, timing)
    rows = write(args, variants, searches, groups, checkpoints, time.perf_counter() - t0, timing)
    for g in groups:
        g.close()
    wall = time.perf_counter() - t0
    print(f"{'variant':<14} {'targets':<14} " + " ".join(f"{b:>8}" for b in checkpoints))
    for vname in variants:
        for group in ("reachable", *[t for t in dict.fromkeys(r["target"] for r in rows) if "reachable" not in t]):
            sel = [r for r in rows if r["variant"] == vname and r["target"].startswith(group)]
            if sel:
                # A checkpoint before a search's first generation has no error yet.
                means = [[r["error_at"][str(b)] for r in sel if r["error_at"][str(b)] is not None]
                         for b in checkpoints]
                print(f"{vname:<14} {group:<14} " + " ".join(f"{np.mean(m):8.2%}" if m else f"{'-':>8}"
                                                             for m in means))
    print(f"wall {wall:.0f} s (simulator {timing['sim_s']:.0f} s), {len(searches)} searches")


def write(args, variants, searches, groups, checkpoints, wall, timing) -> list[dict]:
    """OUT/memetic_study.json with each search's best error at the checkpoints reached so far."""
    rows = []
    results = [r for got in call_all(groups, "results") for r in got]
    restarts = [r for got in call_all(groups, "restarts") for r in got]
    for s, (history, best, evaluations, genome), pools in zip(searches, results, restarts):
        # A checkpoint the search has not reached yet (a study cut short) has no error; one past a spent
        # budget has the search's last.
        spent = evaluations + s["config"].population > s["budget"]
        at = {str(b): min([r["best_error"] for r in history if r["evaluations"] <= b], default=None)
              if spent or evaluations >= b else None for b in checkpoints}
        rows.append({"variant": s["variant"], "target": s["target"], "seed": s["seed"], "decodes": s["decodes"],
                     "restart_decodes": s["restart_decodes"], "restarts": pools, "error_at": at,
                     "best_error": best, "evaluations": evaluations, "best_genome": genome,
                     "curve": [[r["evaluations"], r["best_error"]] for r in history]})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "memetic_study.json").write_text(json.dumps(
        {"device": args.device, "budget": args.budget, "diameter": args.diameter, "variants": variants,
         "reachable": args.reachable, "reachable_seed": args.reachable_seed,
         "reachable_literal": args.reachable_literal,
         "masks": None if args.masks is None else str(args.masks), "decodes": args.decodes if args.masks else 0,
         "wall_s": wall, "workers": len(groups), **timing, "rows": rows},
        indent=1))
    return rows


if __name__ == "__main__":
    main()
