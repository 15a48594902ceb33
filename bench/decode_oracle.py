"""How far the decode alone keeps a start from the target: each reachable target's true design's own fiber
map (a perfect net's answer) decoded as the mask net's maps are (``optim.masks.decode``: the catalog's
lines, greedily, then with the fit), and the fitted decode with swap passes (``optim.masks.swap_face``):
each fiber in turn replaced by the best of the ``--tries`` catalog lines that gain most on what the others
leave, each climbed as the fit climbs, while that gains.

Writes OUT/decode_oracle.json: per arm, each target's error (the literal Eq. 1) and voxel overlap (IoU)
with its true design.

    python bench/decode_oracle.py --out OUT [--targets 10] [--seed 90210] [--diameter 50] [--tries 8]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from decode_fit import iou, voxel_maps  # noqa: E402
from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.masks import decode, line_catalog, swap_face  # noqa: E402
from optim.moves import inert_fiber  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--seed", type=int, default=90210, help="the reachable targets' draw")
    ap.add_argument("--tries", type=int, default=8)
    args = ap.parse_args()
    n, k = args.diameter, 5
    spec = SheetSpec(diameter_voxels=n)
    truth, tops = reachable_designs(args.targets, args.seed, k, spec, args.device)
    catalog, inert = line_catalog(n), inert_fiber(n)
    maps = voxel_maps(truth, n)
    probs = maps.astype(np.float64)
    arms = {"plain": [decode(p, k, catalog, 0.5, inert) for p in probs],
            "fitted": [decode(p, k, catalog, 0.5, inert, fit=True) for p in probs]}
    # decode(..., fit=True, swaps=) swaps the fitted decode's faces, so swap those rather than decode again
    arms["fitted-swaps"] = [np.stack([swap_face(g[f], p[f] - 0.5, n, catalog, args.tries) for f in range(2)])
                            for g, p in zip(arms["fitted"], probs)]
    every = np.concatenate([np.stack(a) for a in arms.values()])
    result = simulate([genome_to_pattern(g) for g in every], spec=spec, device=args.device)
    m, rows = len(tops), {}
    for a, (name, genomes) in enumerate(arms.items()):
        rows[name] = {"errors": [simulation_error(result.top[a * m + t], tops[t]) for t in range(m)],
                      "iou": [iou(voxel_maps(g[None], n)[0], maps[t]) for t, g in enumerate(genomes)]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "decode_oracle.json").write_text(json.dumps(
        {"n": n, "k": k, "seed": args.seed, "tries": args.tries, "device": args.device, "arms": rows}, indent=1))
    for name, row in rows.items():
        print(f"{name:<13} error {np.mean(row['errors']):7.2%}  IoU {np.mean(row['iou']):.3f}  per target: "
              + " ".join(f"{e:.2%}" for e in row["errors"]))


if __name__ == "__main__":
    main()
