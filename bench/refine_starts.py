"""Which starts make ``design --refine`` good: one policy folder's refinement on its held-out set with each of
its starts left out in turn, against the memetic search from scratch with the refinement's own settings,
at several seeds.

    python bench/refine_starts.py --policy runs/policy/model_seed0.zip --refine 100 --seeds 0,1,2 --out OUT

Variants: ``all`` (the policy's design and samples, the library's nearest designs and the mask net's decodes,
whichever the folder has), ``no_masks`` and ``no_library`` (the same folder seen through links that leave
out masks_seed{s}.pt or demos_seed{s}.npz), and ``scratch`` (no start: the memetic search with the
refinement's population and generations). Writes OUT/refine_starts.json (every target's error per variant
and seed) and prints a table of the means over the held-out set, with the spread over seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.held_out import describe, held_out_set  # noqa: E402
from optim.amortized import held_out_report, refine_population  # noqa: E402
from optim.masks import mask_path  # noqa: E402
from optim.memetic import Memetic, MemeticConfig  # noqa: E402
from optim.policy import card_path, load_policy  # noqa: E402
from optim.run import evolve  # noqa: E402
from sim import SheetSpec  # noqa: E402


def linked(policy: Path, folder: Path, leave_out: Path) -> Path:
    """A folder of links to the policy's files, without ``leave_out``: the same policy with one start less."""
    folder.mkdir(parents=True, exist_ok=True)
    for f in policy.parent.iterdir():
        if f.is_file() and f != leave_out and not (folder / f.name).exists():
            (folder / f.name).symlink_to(f.resolve())
    return folder / policy.name


def scratch(policy: Path, out: Path, budget: int, seed: int) -> list[dict]:
    _, meta = load_policy(policy)
    spec = SheetSpec.from_dict({**meta.get("sheet", {}), "diameter_voxels": meta["diameter_voxels"]})
    card = json.loads(card_path(policy).read_text())
    held = card.get("held_out") or describe(2, 2024)
    targets = held_out_set(spec, per_family=held["per_family"], seed=held["seed"],
                           fibers_per_face=meta["fibers_per_face"])
    population = refine_population(budget)
    rows = []
    for t in targets:
        (out / "targets").mkdir(parents=True, exist_ok=True)
        path = out / "targets" / f"{t.name}.npy"
        np.save(path, t.heights)
        config = MemeticConfig(fibers_per_face=meta["fibers_per_face"], population=population,
                               generations=-(-budget // population), trials=1, seed=seed)
        run = out / "runs" / t.name
        found = evolve(run, str(path), Memetic(config), spec, resume=run.exists(), progress=False, budget=budget)
        rows.append({"name": t.name, "family": t.family, "refined_error": found["best_error"]})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", type=Path, required=True)
    ap.add_argument("--refine", type=int, default=100)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", default="all,no_masks,no_library,scratch")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    library = args.policy.with_name(args.policy.stem.replace("model_seed", "demos_seed", 1) + ".npz")
    policies = {"all": args.policy,
                "no_masks": linked(args.policy, args.out / "links_no_masks", mask_path(args.policy)),
                "no_library": linked(args.policy, args.out / "links_no_library", library)}
    results, path = {}, args.out / "refine_starts.json"
    if path.exists():
        results = json.loads(path.read_text())["results"]
    for variant in args.variants.split(","):
        for seed in seeds:
            key = f"{variant}/seed{seed}"
            if key in results:
                continue
            t0 = time.perf_counter()
            where = args.out / variant / f"seed{seed}"
            if variant == "scratch":
                rows = scratch(args.policy, where, args.refine, seed)
            else:
                report = held_out_report(policies[variant], where, refine_sheets=args.refine, seed=seed,
                                         resume=where.exists(), progress=False)
                rows = [{k: r[k] for k in ("name", "family", "refined_error")} for r in report["rows"]]
                rows[0]["starts"] = report["refine_starts"]
            results[key] = {"rows": rows, "mean": float(np.mean([r["refined_error"] for r in rows])),
                            "wall_s": time.perf_counter() - t0}
            path.write_text(json.dumps({"policy": str(args.policy), "refine": args.refine, "results": results},
                                       indent=1))
            print(f"{key}: {results[key]['mean']:.2%} ({results[key]['wall_s']:.0f} s)", flush=True)
    families = sorted({r["family"] for r in next(iter(results.values()))["rows"]})
    print(f"\n| start ({args.refine} sheets) | mean over seeds | per seed | " + " | ".join(families) + " |")
    print("|---|---|---|" + "---|" * len(families))
    for variant in args.variants.split(","):
        runs = [results[f"{variant}/seed{s}"] for s in seeds if f"{variant}/seed{s}" in results]
        means = [r["mean"] for r in runs]
        fam = [np.mean([row["refined_error"] for r in runs for row in r["rows"] if row["family"] == f])
               for f in families]
        print(f"| {variant} | {np.mean(means):.2%} ± {np.std(means):.2%} | "
              + " / ".join(f"{m:.1%}" for m in means) + " | " + " | ".join(f"{v:.1%}" for v in fam) + " |")


if __name__ == "__main__":
    main()
