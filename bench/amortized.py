"""Amortized design: a policy trained on the target distribution, against the GA run afresh on each target.

    python bench/amortized.py --diameter 15 --train-budget 400 --ga-budget 200 --targets 5 --out DIR

Writes DIR/amortized.json and prints a table: per held-out target (never seen in training), the
policy's one-episode error and time, and the GA's best error and time for its budget.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs import TargetDistribution  # noqa: E402
from optim.ga import GA, GAConfig  # noqa: E402
from optim.rl import design, train  # noqa: E402
from optim.run import evolve  # noqa: E402
from sim import SheetSpec  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--diameter", type=int, default=15)
    ap.add_argument("--train-budget", type=int, default=400)
    ap.add_argument("--ga-budget", type=int, default=200)
    ap.add_argument("--targets", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    args.out.mkdir(parents=True, exist_ok=False)
    t0 = time.perf_counter()
    train(args.out / "policy", "distribution", budget=args.train_budget, spec=spec, device=args.device, progress=False)
    train_s = time.perf_counter() - t0
    held = TargetDistribution(spec=spec).held_out(args.targets)
    rows = []
    generations = 1 + (args.ga_budget - 20) // 19
    for k, target in enumerate(held):
        path = args.out / f"target{k}.npy"
        np.save(path, target)
        policy = design(args.out / "policy" / "model_seed0.zip", str(path), device=args.device)
        t1 = time.perf_counter()
        ga = evolve(args.out / f"ga{k}", str(path), GA(GAConfig(generations=generations, seed=k)), spec,
                    device=args.device, progress=False, budget=args.ga_budget)
        rows.append({"target": k, "policy_error": policy["error"], "policy_design_s": policy["design_s"],
                     "policy_total_s": policy["total_s"], "ga_error": ga["best_error"],
                     "ga_evaluations": ga["evaluations"], "ga_s": time.perf_counter() - t1})
    summary = {"diameter": args.diameter, "train_budget": args.train_budget, "train_s": train_s,
               "ga_budget": args.ga_budget, "rows": rows,
               "policy_mean_error": float(np.mean([r["policy_error"] for r in rows])),
               "ga_mean_error": float(np.mean([r["ga_error"] for r in rows]))}
    (args.out / "amortized.json").write_text(json.dumps(summary, indent=1))
    print(f"{'target':>6} {'policy error':>12} {'policy s':>9} {'GA error':>9} {'GA s':>7}")
    for r in rows:
        print(f"{r['target']:>6} {r['policy_error']:>12.2%} {r['policy_total_s']:>9.2f} "
              f"{r['ga_error']:>9.2%} {r['ga_s']:>7.1f}")
    print(f"mean: policy {summary['policy_mean_error']:.2%}, GA {summary['ga_mean_error']:.2%}; "
          f"policy trained on {args.train_budget} sheets in {train_s:.0f} s")


if __name__ == "__main__":
    main()
