"""How far the designs a reachable study ended at are from the designs that made its targets.

Reads OUT/memetic_study.json of ``memetic_study.py --reachable N`` (its best genome per search), draws the same
reachable designs again (``--reachable-seed``, the paper's uniform draw) and, per face, matches the found
fibers to the true ones (the assignment that minimises the summed distances, scipy's ``linear_sum_assignment``;
a fiber's distance to another is the larger of its two endpoints' Chebyshev distances, either way round).
Endpoints off the disc move nothing, so a distance is an upper bound on how different two fibers act.

With ``--swaps`` it also simulates, for each found design, the design with one matched fiber put where its
true one lies, and with one whole face replaced by the true face: whether the way from the found design
to the true one goes downhill a fiber or a face at a time.

    python bench/found_designs.py --study OUT/memetic_study.json [--out OUT/found_designs.json] [--swaps]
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

from optim.evaluate import Evaluator  # noqa: E402
from sim import SheetSpec  # noqa: E402


def fiber_distance(a: np.ndarray, b: np.ndarray) -> int:
    """Voxels: the larger endpoint distance (Chebyshev) between fibers a and b (4,), the nearer way round."""
    return int(min(np.abs(a - b).max(), np.abs(a - b[[2, 3, 0, 1]]).max()))


def matching(found: np.ndarray, true: np.ndarray) -> list[list[tuple[int, int, int]]]:
    """Per face, the best one-to-one matching of found to true fibers (2, k, 4): (found slot, true slot,
    distance) triples."""
    out = []
    for face in range(2):
        cost = np.array([[fiber_distance(f, t) for t in true[face]] for f in found[face]])
        rows, cols = linear_sum_assignment(cost)
        out.append([(int(a), int(b), int(cost[a, b])) for a, b in zip(rows, cols)])
    return out


def matched_distances(found: np.ndarray, true: np.ndarray) -> list[list[int]]:
    """Per face, the distances (sorted) of the best one-to-one matching of found to true fibers (2, k, 4)."""
    return [sorted(d for _, _, d in face) for face in matching(found, true)]


def true_swaps(found: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The found design with each matched fiber that differs put on its true one, then with each face
    replaced whole: designs (m, 2, k, 4) and what each changed."""
    kids, what = [], []
    for face, pairs in enumerate(matching(found, true)):
        for a, b, d in pairs:
            if d:
                kid = found.copy()
                kid[face, a] = true[face, b]
                kids.append(kid)
                what.append(f"face {face} fiber {a} ({d} voxels off)")
        kid = found.copy()
        kid[face] = true[face]
        kids.append(kid)
        what.append(f"face {face} whole")
    return np.stack(kids), what


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, required=True, help="memetic_study.json of a --reachable study")
    ap.add_argument("--out", type=Path, help="where to write the distances (default: beside the study)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--near", type=int, default=5, help="voxels: a found fiber this far or more counts as elsewhere")
    ap.add_argument("--swaps", action="store_true", help="simulate the found designs with true fibers and faces put in")
    ap.add_argument("--variant", help="only the searches of this variant")
    args = ap.parse_args()
    study = json.loads(args.study.read_text())
    rows = [r for r in study["rows"] if r["target"].startswith("reachable")
            and (args.variant is None or r["variant"] == args.variant)]
    if not rows:
        raise SystemExit(f"error: {args.study} has no reachable targets")
    # The study's own count: its targets are the first that settle of twice as many drawn (older studies did
    # not write it, and drew at least as many as their last target's index).
    count = study.get("reachable", 1 + max(int(r["target"].removeprefix("reachable")) for r in rows))
    align = None if study.get("reachable_literal") else "plane"  # as the study scored them
    spec = SheetSpec(diameter_voxels=study["diameter"])
    genomes, tops = reachable_designs(count, study["reachable_seed"], 5, spec, args.device)
    out, far, total, better, tried = [], 0, 0, 0, 0
    for r in rows:
        i = int(r["target"].removeprefix("reachable"))
        found = np.asarray(r["best_genome"])
        dist = matched_distances(found, genomes[i])
        flat = sum(dist, [])
        far, total = far + sum(d >= args.near for d in flat), total + len(flat)
        row = {"variant": r["variant"], "target": r["target"], "best_error": r["best_error"], "top": dist[0],
               "bottom": dist[1]}
        print(f"{r['variant']:<10} {r['target']:<12} {r['best_error']:7.2%}  top {dist[0]}  bottom {dist[1]}")
        if args.swaps:
            kids, what = true_swaps(found, genomes[i])
            # The found design is simulated again beside its changes, on this device, as the baseline.
            evaluate = Evaluator(tops[i], spec, device=args.device, align=align)
            errors = evaluate(np.concatenate([found[None], kids])).errors
            own, errors = float(errors[0]), errors[1:]
            row["found_here"] = own
            row["swaps"] = [{"change": w, "error": float(e)} for w, e in zip(what, errors)]
            better, tried = better + int(np.sum(errors < own)), tried + len(errors)
            print(f"    found, simulated here: {own:.2%}; " + "; ".join(f"{w}: {e:.2%}" for w, e in zip(what, errors)),
                  flush=True)
        out.append(row)
    path = args.out or args.study.with_name("found_designs.json")
    path.write_text(json.dumps({"study": str(args.study), "near": args.near, "far": far, "fibers": total,
                                "swaps_better": better, "swaps": tried, "rows": out}, indent=1))
    print(f"{far} of {total} found fibers are {args.near} voxels or more from their matched true fiber")
    if args.swaps:
        print(f"{better} of {tried} changes toward the true design lower the found design's error")


if __name__ == "__main__":
    main()
