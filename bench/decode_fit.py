"""The mask net's decodes with and without the fit (``optim.masks.fit_face``) and the symmetric maps, on
reachable targets; with ``--also``, of an ensemble of nets too.

On grids larger than ``masks.CATALOG_SIDE`` the decode's catalog holds only the lines between the points
of a lattice (and the rows and columns), so a decode cannot name most fibers of the paper's uniform draw
exactly; the fit moves each decoded line off the lattice to where it covers more of the net's map. The
symmetric decodes read the mean of the net's maps of the target's 8 symmetric images, and each image's own
(``MaskDesigner.designs(symmetric=)``). For each target (the settled shape of a random 5 + 5 design of the
uniform draw, ``--seed``) this draws ``--decodes`` designs in each of the four ways (the same thresholds and
noise), simulates them all in one batch and writes OUT/decode_fit.json: each decode's error (the literal
Eq. 1) and its voxel overlap (IoU) with the design that made the target. Also the oracle: the true
design's own fiber map decoded with and without the fit.

    python bench/decode_fit.py --masks /tmp/mk50/masks_seed0.pt --out OUT/fit --device cuda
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

from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.imitation import canonical  # noqa: E402
from optim.inverse import read_masks  # noqa: E402
from optim.masks import decode, ensemble, line_catalog  # noqa: E402
from optim.moves import inert_fiber  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402


def voxel_maps(genomes: np.ndarray, n: int) -> np.ndarray:
    """bool (m, 2, n * n): the voxels each face's fibers cover."""
    return canonical(genomes, n)[1].any(axis=2)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Voxel overlap of two designs' maps (2, n * n), both faces together."""
    return float((a & b).sum() / max((a | b).sum(), 1))


def decode_args(doc: str, seed: int) -> argparse.Namespace:
    """The command line of a study of a mask net's decodes on reachable targets (``--seed``: their draw)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--masks", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--seed", type=int, default=seed, help="the reachable targets' draw")
    ap.add_argument("--decodes", type=int, default=12)
    ap.add_argument("--also", type=Path, nargs="*", default=[],
                    help="more mask nets for the sheet, read with --masks as one ensemble")
    ap.add_argument("--swaps", type=int, default=0, help="catalog lines tried in each fitted fiber's place: adds "
                    "the arm fitted-symmetric-swaps (optim.masks.swap_face)")
    ap.add_argument("--arms", default="", help="the arms to run, comma-separated (default: all)")
    return ap.parse_args()


def main():
    args = decode_args(__doc__, 2468)
    designer = read_masks(args.masks)
    together = ensemble([designer, *map(read_masks, args.also)])
    n, k = designer.n, designer.k
    spec = SheetSpec(diameter_voxels=n)
    truth, tops = reachable_designs(args.targets, args.seed, k, spec, args.device)
    disc = disc_mask(n)
    t0 = time.perf_counter()
    ways = {"plain": (False, False, designer, 0), "fitted": (True, False, designer, 0),
            "symmetric": (False, True, designer, 0), "fitted-symmetric": (True, True, designer, 0)}
    if args.also:
        ways.update({"ensemble-symmetric": (False, True, together, 0),
                     "ensemble-fitted-sym": (True, True, together, 0)})
    if args.swaps:
        ways["fitted-symmetric-swaps"] = (True, True, designer, args.swaps)
    if args.arms:
        chosen = args.arms.split(",")
        if set(chosen) - set(ways):
            raise SystemExit(f"error: unknown arm(s) {sorted(set(chosen) - set(ways))}; choose from {', '.join(ways)}")
        ways = {name: way for name, way in ways.items() if name in chosen}
    arms = {name: np.stack([net.designs(np.where(disc, t, np.nan), args.decodes, 0, fit, symmetric, swaps)
                            for t in tops]) for name, (fit, symmetric, net, swaps) in ways.items()}
    decode_s = time.perf_counter() - t0
    catalog, inert = line_catalog(n), inert_fiber(n)
    truth_maps = voxel_maps(truth, n)
    oracle = {fit: np.stack([decode(m.astype(np.float64), k, catalog, 0.5, inert, fit=fit) for m in truth_maps])
              for fit in (False, True)}
    every = np.concatenate([a.reshape(-1, 2, k, 4) for a in arms.values()])
    result = simulate([genome_to_pattern(g) for g in every], spec=spec, device=args.device)
    errors = np.array([simulation_error(result.top[i], tops[(i // args.decodes) % len(tops)])
                       for i in range(len(every))]).reshape(len(arms), len(tops), args.decodes)
    rows = {}
    for a, name in enumerate(arms):
        maps = voxel_maps(arms[name].reshape(-1, 2, k, 4), n).reshape(len(tops), args.decodes, 2, -1)
        rows[name] = {
            "errors": errors[a].tolist(),
            "iou": [[iou(maps[t, d], truth_maps[t]) for d in range(args.decodes)] for t in range(len(tops))],
            "oracle_iou": [iou(voxel_maps(oracle[ways[name][0]][t][None], n)[0], truth_maps[t])
                           for t in range(len(tops))],
        }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "decode_fit.json").write_text(json.dumps({
        "masks": str(args.masks), "also": [str(a) for a in args.also], "n": n, "k": k, "seed": args.seed,
        "decodes": args.decodes, "device": args.device, "decode_s": decode_s,
        "arms": rows}, indent=1))
    print(f"{'decodes':<17} {'best of':>8} {'first':>8} {'median':>8} {'IoU':>6} {'oracle IoU':>11}")
    for name, row in rows.items():
        e = np.array(row["errors"])
        print(f"{name:<17} {e.min(1).mean():8.2%} {e[:, 0].mean():8.2%} {np.median(e):8.2%} "
              f"{np.mean(row['iou']):6.3f} {np.mean(row['oracle_iou']):11.3f}")
    for name, row in rows.items():
        print(f"{name:<17} best per target: " + " ".join(f"{v:.2%}" for v in np.array(row["errors"]).min(1)))
    print(f"decoding every arm: {decode_s:.1f} s, {len(tops)} targets")


if __name__ == "__main__":
    main()
