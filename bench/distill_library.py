"""Whether the search's answers make a better library (``fibersheet distill``, ``optim.distill``): a policy's
held-out set scored with its library as trained and again after the default optimizer's best designs for
targets of its training distribution have joined the library.

    python bench/distill_library.py --policy RUN/model_seed0.zip --out DIR --targets 96 --budget 480 --score 100

The policy's folder is copied to DIR/policy and distilled there, so the policy itself is left as it was.
DIR/distilled.json gets the distillation's summary and, with --score N, each library's held-out errors
(one-shot library design, and the policy + N sheets of refinement); DIR/before/ and DIR/after/ hold the two
held-out reports.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.amortized import held_out_report  # noqa: E402
from optim.distill import DistillConfig, distill  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", type=Path, required=True, help="a model_seed*.zip trained on the distribution")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--targets", type=int, default=96, help="training targets searched")
    p.add_argument("--families", default="saddle,monkey_saddle")
    p.add_argument("--budget", type=int, default=480, help="sheets per training target's search")
    p.add_argument("--keep", type=int, default=1, help="designs kept per search (its best, then its pool's)")
    p.add_argument("--seed", type=int, default=0, help="the training targets' draw")
    p.add_argument("--score", type=int, default=0, help="with N > 0: score both libraries on the held-out set, "
                   "policy + N sheets of refinement")
    p.add_argument("--device", default="cpu")
    p.add_argument("--workers", type=int, default=0, help="worker processes for the searches' host work")
    args = p.parse_args(argv)
    config = DistillConfig(targets=args.targets, budget=args.budget,
                           families=tuple(f for f in args.families.split(",") if f), keep=args.keep, seed=args.seed)
    copy = args.out / "policy"
    if not copy.exists():
        shutil.copytree(args.policy.parent, copy, ignore=shutil.ignore_patterns("distill*", "tb"))
    t0 = time.perf_counter()
    summary = distill(copy / args.policy.name, config, device=args.device, workers=args.workers,
                      resume=any(copy.glob("distill_seed*.pkl")))  # a cut call goes on where it stopped
    summary["distill_s"] = time.perf_counter() - t0
    print(f"distilled {summary['distilled']} designs from {args.targets} targets in {summary['distill_s']:.0f} s; the "
          f"searches' mean error {100 * summary['mean_error']:.2f} %", flush=True)
    record = args.out / "distilled.json"  # written after each part, so a cut call keeps what it finished
    record.write_text(json.dumps(summary, indent=1))
    if args.score:
        for label, path in (("before", args.policy), ("after", copy / args.policy.name)):
            s = held_out_report(path, args.out / label, refine_sheets=args.score, device=args.device, progress=False)
            summary[label] = {key: s[key] for key in ("one_shot", "library", "refined")}
            summary[label]["rows"] = [{key: r[key] for key in ("name", "library_error", "refined_error")}
                                      for r in s["rows"]]
            print(f"{label}: library {100 * s['library']['mean_error']:.2f} %, policy + {args.score} sheets "
                  f"{100 * s['refined']['mean_error']:.2f} %", flush=True)
            record.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
