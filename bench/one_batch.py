"""How the best of one batch (``optim.amortized.one_batch``) improves with the batch's size and the share of
the library's crossed and shifted designs, on a policy's held-out set: for each setting, the mean error, where the
winners came from, and one target's time alone with its simulation (median of three, warm; with --time-all,
every target's alone, once each, since the settling and so the time depend on the target).

    python bench/one_batch.py --policy RUN/model_seed0.zip --sizes 1,16,64,256 --crosses 0,0.25 --shifts 0,0.25 \
        --device cuda --out DIR

DIR/one_batch.json holds every target's error and source per setting; the last lines printed are the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rl_study import device_name  # noqa: E402

from envs.held_out import describe, held_out_set  # noqa: E402
from optim.amortized import _sheet, one_batch  # noqa: E402
from optim.policy import load_policy  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", type=Path, required=True)
    ap.add_argument("--sizes", default="1,16,64,256", help="comma-separated batch sizes (default %(default)s)")
    ap.add_argument("--crosses", default="0.25",
                    help="comma-separated shares of the batch for the library's crossed designs (default %(default)s)")
    ap.add_argument("--shifts", default="0",
                    help="comma-separated shares of the batch for the library's designs with a face moved whole "
                         "(default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--held-out-seed", type=int, default=None,
                    help="draw the held-out set with this seed instead of the policy's own (targets that no "
                         "choice of shares was made on)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--time-all", action="store_true",
                    help="time every target alone (once each, warm) instead of the first target three times")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
        shares = [(float(c), float(s)) for c in args.crosses.split(",") for s in args.shifts.split(",")]
    except ValueError:
        ap.error(f"--sizes, --crosses and --shifts take comma-separated numbers, got {args.sizes!r}, "
                 f"{args.crosses!r} and {args.shifts!r}")
    if not all(0 <= c <= 1 and 0 <= s <= 1 for c, s in shares):
        ap.error(f"--crosses and --shifts: shares of a batch lie in [0, 1], got {args.crosses!r} and {args.shifts!r}")
    if not sizes or min(sizes) < 1:
        ap.error(f"--sizes: every batch is at least 1 sheet, got {args.sizes!r}")
    model, meta = load_policy(args.policy)
    held = meta.get("held_out") or describe(2, 2024)
    seed = held["seed"] if args.held_out_seed is None else args.held_out_seed
    targets = held_out_set(_sheet(meta), per_family=held["per_family"], seed=seed,
                           fibers_per_face=meta["fibers_per_face"], device=args.device)
    heights = [t.heights for t in targets]
    one_batch(args.policy, model, meta, heights[:1], max(sizes), seed=args.seed, device=args.device)  # warm up
    out = {"device": args.device, "device_name": device_name(args.device), "policy": str(args.policy),
           "held_out_seed": seed, "targets": [t.name for t in targets], "rows": {}}
    done = set()
    for size in sizes:
        for cross, shift in shares:
            if (size, int(cross * size), int(shift * size)) in done:  # the same batch: a share rounds to as many
                continue
            done.add((size, int(cross * size), int(shift * size)))
            rows = one_batch(args.policy, model, meta, heights, size, seed=args.seed, crosses=cross, shifts=shift,
                             device=args.device)
            times = []
            for alone in [heights[i:i + 1] for i in range(len(heights))] if args.time_all else [heights[:1]] * 3:
                t0 = time.perf_counter()
                one_batch(args.policy, model, meta, alone, size, seed=args.seed, crosses=cross, shifts=shift,
                          device=args.device)
                times.append(time.perf_counter() - t0)
            label = f"{size}, crosses {cross:g}, shifts {shift:g}"
            out["rows"][label] = {"errors": [r["error"] for r in rows], "sources": [r["source"] for r in rows],
                                  "sheets": [r["sheets"] for r in rows], "single_s": float(np.median(times)),
                                  "max_single_s": float(np.max(times)), "times_s": times}
            print(f"batch {label}: {np.mean(out['rows'][label]['errors']):.2%}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "one_batch.json").write_text(json.dumps(out, indent=1))
    print(f"\n{len(targets)} held-out targets, {out['device_name']}\n")
    alone = "every target alone: median / max" if args.time_all else "one target alone"
    print(f"| batch | mean error | median | winners (source: targets) | {alone} |")
    print("|---|---|---|---|---|")
    for size, row in out["rows"].items():
        won = {s: row["sources"].count(s) for s in dict.fromkeys(row["sources"])}
        took = f"{row['single_s']:.2f} / {row['max_single_s']:.2f} s" if args.time_all else f"{row['single_s']:.2f} s"
        print(f"| {size} | {np.mean(row['errors']):.2%} | {np.median(row['errors']):.2%} | "
              f"{', '.join(f'{s}: {c}' for s, c in won.items())} | {took} |")


if __name__ == "__main__":
    main()
