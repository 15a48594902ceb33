"""How near a library of simulated shapes comes to the held-out targets, by what the library holds.

``design``'s one-shot answer is the policy's design or the library's nearest shape, whichever is nearer the
target; the library is the demonstrations, random designs of the training distribution. This study
simulates as many designs of each kind (those that settle with enough relief are kept): random designs and
lattices (``optim.imitation.lattice_designs``: evenly spaced parallel chords along a random quadric's
directions), and a library of half of each as well. It scores each held-out target by its nearest shape, as
``design`` does (the grid's 8 images, offset and tilt removed). Nothing is trained.
``--sizes`` also scores the random library's first so many designs, to see how the nearest shape improves
with the library's size.

    python bench/library_mix.py --out /tmp/mix --sheets 2000 --diameter 25
    python bench/library_mix.py --out /tmp/mix --sheets 100000 --kinds random --sizes 12500,25000,50000 --device cuda
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from envs.held_out import ALIGN, held_out_set
from optim.amortized import library_errors
from optim.imitation import demonstrations
from sim import RelaxConfig, SheetSpec


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--sheets", type=int, default=2000, help="designs simulated per kind")
    p.add_argument("--diameter", type=int, default=25)
    p.add_argument("--fibers", type=int, default=5)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kinds", default="random,lattice", help="random, lattice, or both (then also half of each)")
    p.add_argument("--sizes", default="", help="prefixes of the random library to score as well, e.g. 1000,10000")
    args = p.parse_args()
    kinds = [k for k in args.kinds.split(",") if k]
    if not kinds or set(kinds) - {"random", "lattice"}:
        p.error(f"--kinds must name random and/or lattice, got {args.kinds!r}")
    try:
        sizes = [int(v) for v in args.sizes.split(",") if v]
    except ValueError:
        p.error(f"--sizes must be whole numbers of designs, e.g. 1000,10000, got {args.sizes!r}")
    if sizes and "random" not in kinds:
        p.error("--sizes are prefixes of the random library: add random to --kinds")
    if any(not 1 <= size <= args.sheets for size in sizes):
        p.error(f"each of --sizes must be between 1 and --sheets ({args.sheets}), got {args.sizes!r}")
    spec, relax = SheetSpec(diameter_voxels=args.diameter), RelaxConfig()
    args.out.mkdir(parents=True, exist_ok=True)
    targets = held_out_set(spec, fibers_per_face=args.fibers, relax=relax, device=args.device)
    shapes, times = {}, {}
    for kind, lattices in (("random", 0.0), ("lattice", 1.0)):
        if kind not in kinds:
            continue
        t0 = time.perf_counter()
        shapes[kind], _ = demonstrations(args.sheets, args.fibers, spec, relax, args.device, args.seed,
                                         lattices=lattices)
        times[kind] = time.perf_counter() - t0
    libraries = dict(shapes)
    if len(shapes) == 2:
        half = {kind: s[: len(s) // 2] for kind, s in shapes.items()}
        libraries["half and half"] = np.concatenate([half["random"], half["lattice"]])
    if "random" in shapes:
        # The first designs of a size: those kept of the first `size` simulated, near enough.
        kept = len(shapes["random"]) / args.sheets
        libraries.update({f"random, first {size}": shapes["random"][: int(size * kept)] for size in sizes})
    rows = {}
    for name, lib in libraries.items():
        t0 = time.perf_counter()
        errors = library_errors(lib, [t.heights for t in targets], [ALIGN] * len(targets)).min(axis=(1, 2))
        rows[name] = {"shapes": len(lib), "mean": float(errors.mean()),
                      "lookup_s_per_target": (time.perf_counter() - t0) / len(targets),
                      "per_target": {t.name: float(e) for t, e in zip(targets, errors)}}
    (args.out / "library_mix.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                           "sim_s": times, "libraries": rows}, indent=2))
    names = [t.name for t in targets]
    print("| library | shapes | mean | lookup a target | " + " | ".join(names) + " |")
    for name, row in rows.items():
        per = " | ".join(f"{100 * row['per_target'][t]:.1f}" for t in names)
        print(f"| {name} | {row['shapes']} | {100 * row['mean']:.2f} % | {row['lookup_s_per_target']:.2f} s | {per} |")


if __name__ == "__main__":
    main()
