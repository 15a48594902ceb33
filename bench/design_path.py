"""How a search's best design on a reachable target relates to the design that made the target.

The reachable targets of ``memetic_study.py`` are the settled shapes of known random designs. For each named
search of a study's JSON this rebuilds its target's design, gives the share of fiber voxels the two designs
have in common (the Jaccard index per face), and walks from the found design to the true one: the found
fibers are matched to the true ones per face (least endpoint distance), then replaced one at a time, each step
taking the replacement that simulates best. The walk's errors say whether the true design lies downhill of
the found one. Writes OUT/design_path.json.

    python bench/design_path.py --study OUT/reach/memetic_study.json --targets reachable0,reachable6 --out OUT/path
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import Evaluator  # noqa: E402
from optim.moves import fiber_gap  # noqa: E402
from sim import SheetSpec  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402


def shared(a: np.ndarray, b: np.ndarray, n: int) -> list[float]:
    """Per face, the Jaccard index of two designs' fiber voxels on the disc."""
    disc = disc_mask(n)
    out = []
    for face in range(2):
        x, y = (np.any([fiber_mask(f, n) for f in g[face]], axis=0) & disc for g in (a, b))
        out.append(float((x & y).sum() / max((x | y).sum(), 1)))
    return out


def matched(found: np.ndarray, true: np.ndarray) -> list[tuple[int, int, int]]:
    """(face, found slot, true slot): per face, the assignment of least endpoint distance (either end order)."""
    pairs = []
    for face in range(2):
        cost = np.array([[fiber_gap(a, b) for b in true[face]] for a in found[face]])
        rows, cols = linear_sum_assignment(cost)
        pairs += [(face, int(j), int(i)) for j, i in zip(rows, cols)]
    return pairs


def walk(found: np.ndarray, true: np.ndarray, evaluator: Evaluator) -> list[dict]:
    """The greedy path from ``found`` to ``true``, one matched fiber replaced a step."""
    current, pairs, path = found.copy(), matched(found, true), []
    while pairs:
        children = []
        for face, j, i in pairs:
            child = current.copy()
            child[face, j] = true[face, i]
            children.append(child)
        errors = evaluator(np.array(children)).errors
        best = int(np.argmin(errors))
        current = children[best]
        path.append({"replaced": pairs.pop(best), "error": float(errors[best]),
                     "worst_step": float(np.max(errors))})
    return path


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", type=Path, required=True, help="a memetic_study.json with reachable targets")
    ap.add_argument("--targets", required=True, help="its searches' target labels, e.g. reachable0,reachable6")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--aligned", action="store_true",
                    help="for a study JSON that does not say: its reachable targets were scored with offset and tilt "
                         "removed (without --reachable-literal)")
    args = ap.parse_args()
    study = json.loads(args.study.read_text())
    rows = {r["target"]: r for r in study["rows"]}
    wanted = [t for t in args.targets.split(",") if t]
    missing = [t for t in wanted if t not in rows or not t.startswith("reachable")]
    if missing:
        raise SystemExit(f"error: {args.study} has no reachable search named {', '.join(missing)}")
    spec = SheetSpec(diameter_voxels=study["diameter"])
    count = 1 + max(int(r["target"][len("reachable"):]) for r in study["rows"] if r["target"].startswith("reachable"))
    k = np.array(rows[wanted[0]]["best_genome"]).shape[1]
    genomes, tops = reachable_designs(count, study["reachable_seed"], k, spec, args.device)
    # The walk scores as the study did (its JSON says so; older ones do not, hence --aligned).
    align = None if study.get("reachable_literal", not args.aligned) else "plane"
    out = {"study": str(args.study), "diameter": spec.diameter_voxels, "targets": {}}
    for name in wanted:
        i, found = int(name[len("reachable"):]), np.array(rows[name]["best_genome"])
        evaluator = Evaluator(tops[i], spec, device=args.device, align=align)
        path = walk(found, genomes[i], evaluator)
        common = shared(found, genomes[i], spec.diameter_voxels)
        out["targets"][name] = {"found_error": rows[name]["best_error"], "shared": common, "path": path}
        print(f"{name}: found {rows[name]['best_error']:.2%}, shared {np.round(common, 2)}, path "
              + " ".join(f"{p['error']:.2%}" for p in path), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "design_path.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
