"""The mask net in a loop: decode the target pushed past the best shape so far, against more decodes of the
target itself, for the same number of simulated sheets (bench/NOTES.md, "The mask net starting the search").

A learned inverse G that misses the target y by r = y - F(G(y)) might do better on y + a r: the net is asked
for a shape that overshoots by the miss. Each round decodes ``--per`` designs of y + a (y - best top) and
simulates them; the plain arm simulates ``--per`` more decodes of y a round (``MaskDesigner.designs``, whose
first decodes are at set thresholds and the rest noisy). Targets: the reachable ones of
``memetic_study.py`` (the shapes of random 5 + 5 designs, the literal Eq. 1).

    python bench/corrected_decodes.py --masks runs/masks/masks_seed0.pt --out OUT [--targets 3] [--alphas 1,0.5]

Writes OUT/corrected_decodes.json: per target and arm, the best error after each round.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memetic_study import reachable  # noqa: E402

from optim.evaluate import Evaluator  # noqa: E402
from optim.inverse import read_masks  # noqa: E402
from sim import SheetSpec  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--masks", type=Path, required=True, help="masks_seed0.pt (fibersheet masks)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--targets", type=int, default=3)
    ap.add_argument("--reachable-seed", type=int, default=90210)
    ap.add_argument("--rounds", type=int, default=3, help="rounds after the first decodes")
    ap.add_argument("--per", type=int, default=12, help="designs simulated a round")
    ap.add_argument("--alphas", default="1,0.5", help="the overshoot a of each corrected arm")
    args = ap.parse_args()
    designer = read_masks(args.masks)
    n, alphas = designer.n, [float(a) for a in args.alphas.split(",")]
    spec, disc = SheetSpec(diameter_voxels=n), disc_mask(n)
    rows, t0 = [], time.perf_counter()
    for i, y in enumerate(reachable(args.targets, args.reachable_seed, designer.k, spec, args.device)):
        evaluate = Evaluator(y, spec, device=args.device, align=None)
        plain = designer.designs(np.where(disc, y, np.nan), args.per * (args.rounds + 1), 0)
        scores = evaluate(plain)
        row = {"target": f"reachable{i}",
               "decodes": [float(np.min(scores.errors[:args.per * (r + 1)])) for r in range(args.rounds + 1)]}
        for a in alphas:
            errors, tops = list(scores.errors[:args.per]), list(scores.tops[:args.per])
            curve = [float(np.min(errors))]
            for r in range(args.rounds):
                best = tops[int(np.argmin(errors))]
                got = evaluate(designer.designs(np.where(disc, y + a * (y - best), np.nan), args.per, r + 1))
                errors += list(got.errors)
                tops += list(got.tops)
                curve.append(float(np.min(errors)))
            row[f"corrected a={a:g}"] = curve
        rows.append(row)
        print(row["target"], {k: f"{v[-1]:.2%}" for k, v in row.items() if k != "target"}, flush=True)
    arms = [k for k in rows[0] if k != "target"]
    means = {k: [float(np.mean([r[k][j] for r in rows])) for j in range(args.rounds + 1)] for k in arms}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "corrected_decodes.json").write_text(json.dumps(
        {"masks": str(args.masks), "per": args.per, "rounds": args.rounds, "reachable_seed": args.reachable_seed,
         "device": args.device, "wall_s": time.perf_counter() - t0, "means": means, "rows": rows}, indent=1))
    print(f"{'arm':<18} " + " ".join(f"{args.per * (j + 1):>8}" for j in range(args.rounds + 1)))
    for k, m in means.items():
        print(f"{k:<18} " + " ".join(f"{v:8.2%}" for v in m))


if __name__ == "__main__":
    main()
