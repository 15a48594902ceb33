"""How far the designs a reachable study ended at are from the designs that made its targets.

Reads OUT/memetic_study.json of ``memetic_study.py --reachable N`` (its best genome per search), draws the same
reachable designs again (``--reachable-seed``, the paper's uniform draw) and, per face, matches the found
fibers to the true ones (the assignment that minimises the summed distances, scipy's ``linear_sum_assignment``;
a fiber's distance to another is the larger of its two endpoints' Chebyshev distances, either way round).
Endpoints off the disc move nothing, so a distance is an upper bound on how different two fibers act.

    python bench/found_designs.py --study OUT/memetic_study.json [--out OUT/found_designs.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memetic_study import reachable_designs  # noqa: E402

from sim import SheetSpec  # noqa: E402


def fiber_distance(a: np.ndarray, b: np.ndarray) -> int:
    """Voxels: the larger endpoint distance (Chebyshev) between fibers a and b (4,), the nearer way round."""
    return int(min(np.abs(a - b).max(), np.abs(a - b[[2, 3, 0, 1]]).max()))


def matched_distances(found: np.ndarray, true: np.ndarray) -> list[list[int]]:
    """Per face, the distances (sorted) of the best one-to-one matching of found to true fibers (2, k, 4)."""
    out = []
    for face in range(2):
        cost = np.array([[fiber_distance(f, t) for t in true[face]] for f in found[face]])
        rows, cols = linear_sum_assignment(cost)
        out.append(sorted(int(c) for c in cost[rows, cols]))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, required=True, help="memetic_study.json of a --reachable study")
    ap.add_argument("--out", type=Path, help="where to write the distances (default: beside the study)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--near", type=int, default=5, help="voxels: a found fiber this far or more counts as elsewhere")
    args = ap.parse_args()
    study = json.loads(args.study.read_text())
    rows = [r for r in study["rows"] if r["target"].startswith("reachable")]
    if not rows:
        raise SystemExit(f"error: {args.study} has no reachable targets")
    count = 1 + max(int(r["target"].removeprefix("reachable")) for r in rows)
    genomes, _ = reachable_designs(count, study["reachable_seed"], 5, SheetSpec(diameter_voxels=study["diameter"]),
                                   args.device)
    out, far, total = [], 0, 0
    for r in rows:
        true = genomes[int(r["target"].removeprefix("reachable"))]
        dist = matched_distances(np.asarray(r["best_genome"]), true)
        flat = sum(dist, [])
        far, total = far + sum(d >= args.near for d in flat), total + len(flat)
        out.append({"variant": r["variant"], "target": r["target"], "best_error": r["best_error"],
                    "top": dist[0], "bottom": dist[1]})
        print(f"{r['variant']:<10} {r['target']:<12} {r['best_error']:7.2%}  top {dist[0]}  bottom {dist[1]}")
    path = args.out or args.study.with_name("found_designs.json")
    path.write_text(json.dumps({"study": str(args.study), "near": args.near, "far": far, "fibers": total,
                                "rows": out}, indent=1))
    print(f"{far} of {total} found fibers are {args.near} voxels or more from their matched true fiber")


if __name__ == "__main__":
    main()
