"""Do a reachable target's own fibers stand out in its curvature, so that a line search on the target (a Hough
transform of its bends) could read them off?

A top fiber curls the sheet up along itself and a bottom one down, so the bend along a line, +h_uu over its
voxels for a top fiber and -h_uu for a bottom one, is the natural score for "a fiber lies here". For each
reachable target (the settled shape of a random k + k design, ``memetic_study.reachable_designs``) this scores
the target's own 2k fibers and ``--lines`` random lines of the paper's uniform draw on each face, by the mean
and by the sum of that bend (the curvature by derivatives of a Gaussian, ``evaluate.second_derivatives``), and
gives each true fiber's rank: the share of random lines that score higher. Writes OUT/curvature_lines.json.

    python bench/curvature_lines.py --diameter 25 --targets 6 --out /tmp/lines
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import second_derivatives  # noqa: E402
from sim import SheetSpec  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def bends(hessian: np.ndarray, fiber: np.ndarray, face: int, n: int) -> np.ndarray:
    """The bend the face asks of ``fiber`` (x0, y0, x1, y1) at each of its voxels on the disc, 1/voxel^2 x m."""
    u = np.array([fiber[2] - fiber[0], fiber[3] - fiber[1]], float)
    if not u.any():
        return np.zeros(0)
    u /= np.linalg.norm(u)
    huu = u[0] ** 2 * hessian[0] + u[1] ** 2 * hessian[1] + 2 * u[0] * u[1] * hessian[2]
    return (1.0 if face == 0 else -1.0) * huu[fiber_mask(fiber, n)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--targets", type=int, default=6)
    ap.add_argument("--target-seed", type=int, default=4242)
    ap.add_argument("--fibers", type=int, default=5, help="fibers per face")
    ap.add_argument("--lines", type=int, default=3000, help="random lines a true fiber is ranked among")
    ap.add_argument("--sigmas", default="1,1.5", help="the curvature's Gaussian widths, voxels")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    n, k = args.diameter, args.fibers
    disc = disc_mask(n)
    genomes, tops = reachable_designs(args.targets, args.target_seed, k, SheetSpec(diameter_voxels=n), args.device)
    lines = np.random.default_rng(args.seed).integers(0, n, size=(args.lines, 4))
    score = {"mean": lambda b: b.mean() if b.size >= 2 else -np.inf,
             "sum": lambda b: b.sum() if b.size >= 2 else -np.inf}
    summary = []
    for sigma in (float(s) for s in args.sigmas.split(",")):
        ranks = {name: [] for name in score}
        for true, target in zip(genomes, tops):
            hessian = second_derivatives(np.where(disc, target - target[disc].mean(), 0.0), disc, sigma)
            for face in range(2):
                line_bends = [bends(hessian, line, face, n) for line in lines]
                for name, f in score.items():
                    others = np.array([f(b) for b in line_bends])
                    ranks[name] += [float((others > f(bends(hessian, fiber, face, n))).mean()) for fiber in true[face]]
        for name, r in ranks.items():
            r = np.array(r)
            summary.append({"sigma": sigma, "score": name, "fibers": len(r), "median_rank": float(np.median(r)),
                            "in_top_5pc": float((r < 0.05).mean()), "in_top_1pc": float((r < 0.01).mean()),
                            "ranks": r.tolist()})
            print(f"sigma {sigma:g}, {name} bend: {len(r)} true fibers, median share of random lines above "
                  f"{np.median(r):.3f}; in the top 5 % {(r < 0.05).mean():.2f}, top 1 % {(r < 0.01).mean():.2f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "curvature_lines.json").write_text(json.dumps({
        "diameter": n, "fibers_per_face": k, "target_seed": args.target_seed, "lines": args.lines,
        "machine": platform.processor() or platform.machine(), "device": args.device, "rows": summary}, indent=1))


if __name__ == "__main__":
    main()
