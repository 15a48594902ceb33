"""How long ``design`` spends looking up the library, against scoring every image of every shape.

The library of ``train --imitation`` holds tens of thousands of simulated shapes; ``design`` and the
refinement's starts look each target up in it, in all 8 symmetries of the grid. Until ``library_errors``
every image of every shape was scored with ``simulation_error`` (8 x the library's size per target); now
the target's inverse images are scored against the library projected once, as one L1 distance matrix. The
lookup's cost does not depend on the shapes' values, so the library is a synthetic one: smooth cubic
surfaces on the disc, float32 as the demonstrations are, saved as ``train`` saves them (uncompressed) and
compressed (as it did before), to time the loading each ``design`` pays.

    python bench/library_lookup.py --out OUT --shapes 50000 --targets 12

Writes OUT/library_lookup.json: the medians of --repeats runs, for one target (what ``design`` pays,
loading the library included) and for --targets at once (what the held-out report pays), and the largest
difference between the two ways' errors.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.amortized import library_errors  # noqa: E402
from optim.imitation import symmetries  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402


def every_image(shapes, targets, aligns) -> np.ndarray:
    """The way before: every image of every shape scored against every target."""
    n = shapes.shape[-1]
    src, _ = symmetries(n)
    flat = shapes.reshape(len(shapes), -1)
    errors = np.empty((len(targets), 8, len(shapes)))
    for s in range(8):
        images = flat[:, src[s]].reshape(shapes.shape)
        for e, (t, align) in enumerate(zip(targets, aligns)):
            errors[e, s] = simulation_error(images, t, align=align)
    return errors


def surfaces(count: int, n: int, rng) -> np.ndarray:
    """(count, n, n) float32: random cubics of a few millimetres on the disc, NaN off it."""
    c = (n - 1) / 2
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = (i - c) / c, (j - c) / c
    basis = np.stack([x * x, y * y, x * y, x ** 3, y ** 3, x * x * y, x * y * y])
    out = np.einsum("lk,kij->lij", rng.normal(size=(count, len(basis))), basis) * 0.004
    out[:, ~disc_mask(n)] = np.nan
    return out.astype(np.float32)


def timed(f, repeats: int) -> tuple[float, object]:
    times, value = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        value = f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), value


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--shapes", type=int, default=50_000)
    ap.add_argument("--targets", type=int, default=12)
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.shapes < 1 or args.targets < 1 or args.repeats < 1:
        raise SystemExit("error: --shapes, --targets and --repeats must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    n = args.diameter
    library, packed = args.out / "library.npz", args.out / "library-compressed.npz"
    shapes = surfaces(args.shapes, n, rng)
    np.savez(library, targets=shapes)
    np.savez_compressed(packed, targets=shapes)
    targets = list(surfaces(args.targets, n, rng).astype(np.float64))
    aligns = ["plane"] * args.targets  # a user's targets, as design scores them

    def load(path=library):
        with np.load(path) as saved:
            return saved["targets"]

    load_s, shapes = timed(load, args.repeats)
    packed_s, _ = timed(lambda: load(packed), args.repeats)
    library_errors(shapes, targets[:1], aligns[:1])  # torch's import and first call
    one_new, _ = timed(lambda: library_errors(load(), targets[:1], aligns[:1]), args.repeats)
    one_old, _ = timed(lambda: every_image(load(), targets[:1], aligns[:1]), args.repeats)
    all_new, new = timed(lambda: library_errors(shapes, targets, aligns), args.repeats)
    all_old, old = timed(lambda: every_image(shapes, targets, aligns), args.repeats)
    library.unlink()
    packed.unlink()
    result = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
              "shapes": args.shapes, "targets": args.targets, "diameter": n, "repeats": args.repeats,
              "load_s": {"uncompressed": load_s, "compressed": packed_s},
              "one_target_s": {"library_errors": one_new, "every_image": one_old},
              "all_targets_s": {"library_errors": all_new, "every_image": all_old},
              "speedup": {"one_target": one_old / one_new, "all_targets": all_old / all_new},
              "max_abs_difference": float(np.max(np.abs(new - old))),
              "same_nearest": bool(all(np.argmin(new[e]) == np.argmin(old[e]) for e in range(args.targets)))}
    (args.out / "library_lookup.json").write_text(json.dumps(result, indent=1))
    print(f"{args.shapes} shapes x 8 symmetries, {n}-voxel sheet, on {result['machine']} (medians of {args.repeats}):")
    print("| lookup | one target (library loaded) | all targets |\n|---|---|---|")
    for key in ("every_image", "library_errors"):
        print(f"| {key} | {result['one_target_s'][key]:.2f} s | {result['all_targets_s'][key]:.2f} s "
              f"({args.targets}) |")
    print(f"loading the library: {load_s:.2f} s ({packed_s:.2f} s compressed); largest difference "
          f"{result['max_abs_difference']:.1e}; same nearest shape for every target: {result['same_nearest']}")


if __name__ == "__main__":
    main()
