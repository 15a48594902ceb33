"""Whether a search's best design has a downhill whole-face move (``optim.moves.face_moves``).

For each search of a ``memetic_study.py`` result on the paper's saddle, this simulates every whole-face move
of its best design: a face's fibers moved together by a voxel in 8 directions, or spread or drawn together
by a voxel a place. A design the search stopped at can be a local optimum of its one-fiber moves and still
have a face move that goes down. Writes OUT/face_moves.json and prints a line a search.

    python bench/face_moves.py STUDY/memetic_study.json --out OUT
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.moves import face_moves  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402
from sim.targets import load_target  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    study = json.loads(args.study.read_text())
    spec = SheetSpec(diameter_voxels=study["diameter"])
    n = spec.diameter_voxels
    target = load_target("saddle", spec, RelaxConfig(), args.device)
    rows = [r for r in study["rows"] if r["target"] == "saddle"]
    if not rows:
        raise SystemExit(f"error: {args.study} has no search on the saddle")
    out = []
    for r in rows:
        genome = np.asarray(r["best_genome"])
        moves = face_moves(genome, n)
        result = simulate([genome_to_pattern(g) for g in [genome, *moves]], spec=spec, device=args.device)
        errors = np.asarray(simulation_error(result.top, target))
        best = int(np.argmin(errors[1:]))
        out.append({"variant": r["variant"], "seed": r["seed"], "found": float(errors[0]),
                    "moves": len(moves), "downhill": int((errors[1:] < errors[0]).sum()),
                    "best_move": float(errors[1 + best]), "best_genome": moves[best].tolist()})
        o = out[-1]
        print(f"{o['variant']:<14} seed {o['seed']}: found {o['found']:.2%}, best face move {o['best_move']:.2%}, "
              f"{o['downhill']} of {o['moves']} downhill", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "face_moves.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
