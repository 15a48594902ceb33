"""Design quality on equal budgets: ``fibersheet compare`` over the paper's targets and reachable ones.

Reachable targets are the simulated top shapes of random designs (k endpoints uniform over the grid per
face, as the paper's GA draws them), from a seed no optimizer uses; each target's design is written beside
its ``.npy``. Writes OUT/study.json (compare's rows plus each method's best error at fixed budgets) and
OUT/compare.md, and prints a table.

    python bench/search_study.py --out bench/results/study --device cuda --budget 2400 --seeds 5 \
        --targets saddle,monkey_saddle --reachable 10 --methods memetic,ga
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.compare import compare  # noqa: E402
from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402


def reachable_targets(folder: Path, count: int, seed: int, k: int, spec: SheetSpec, device: str) -> list[str]:
    """count .npy targets, each the settled top of a random k + k design; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    n = spec.diameter_voxels
    genomes = random_genomes(np.random.default_rng(seed), 2 * count, k, n)
    result = simulate([genome_to_pattern(g) for g in genomes], spec=spec, device=device)
    paths = []
    for g, top, ok in zip(genomes, result.top, result.converged):
        if not ok or len(paths) == count:
            continue
        path = folder / f"reachable{len(paths)}.npy"
        np.save(path, top)
        path.with_suffix(".json").write_text(json.dumps(genome_to_pattern(g).to_dict()))
        paths.append(str(path))
    return paths


def error_at(curve_rows, budgets):
    """Best error at each budget (sheets per seed) from a method's history rows, per seed."""
    out = {}
    for b in budgets:
        per_seed = {}
        for r in curve_rows:
            if r["evaluations"] / r["trials"] <= b:
                per_seed[r["trial"]] = min(per_seed.get(r["trial"], np.inf), r["best_error"])
        out[str(b)] = [per_seed.get(t, None) for t in range(curve_rows[0]["trials"])] if curve_rows else []
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--budget", type=int, default=2400, help="simulated sheets per seed")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--targets", default="saddle,monkey_saddle", help="named targets (may be empty)")
    ap.add_argument("--reachable", type=int, default=0, help="how many reachable random-design targets")
    ap.add_argument("--reachable-seed", type=int, default=90210)
    ap.add_argument("--methods", default="memetic,ga")
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--checkpoints", default="240,2400,24000", help="budgets at which to read each best error")
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    targets = [t for t in args.targets.split(",") if t]
    if args.reachable:
        targets += reachable_targets(args.out / "targets", args.reachable, args.reachable_seed, 5, spec, args.device)
    t0 = time.perf_counter()
    rows = compare(args.out / "compare", targets, args.methods.split(","), args.budget, args.seeds, None, spec,
                   RelaxConfig(), args.device, progress=False).rows
    budgets = [int(b) for b in args.checkpoints.split(",")]
    for row in rows:
        history = json.loads((Path(row["folder"]) / "history.json").read_text())
        for r in history:
            r["trials"] = row["seeds"]
        row["error_at"] = error_at(history, budgets)
    (args.out / "study.json").write_text(json.dumps({"device": args.device, "budget": args.budget, "seeds": args.seeds,
                                                     "diameter": args.diameter, "wall_s": time.perf_counter() - t0,
                                                     "rows": rows}, indent=1))
    print(f"{'target':<16} {'method':<8} {'mean':>7} {'best':>7} {'std':>6} {'sheets/seed':>11} {'wall s':>7}")
    for r in rows:
        name = Path(r["target"]).stem if r["target"].endswith(".npy") else r["target"]
        print(f"{name:<16} {r['method']:<8} {r['mean_error']:7.2%} {r['best_error']:7.2%} {r['std_error']:6.2%} "
              f"{r['evaluations'] / r['seeds']:11.0f} {r['wall_s']:7.1f}")


if __name__ == "__main__":
    main()
