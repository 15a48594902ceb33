"""The error landscape the searches face: why the paper's GA stalls on this sheet.

1. Sensitivity: every one-voxel move of one endpoint of a design (8 directions), scored against the
   design's own shape, for the hand saddle and for random designs; split by whether the moved fiber was
   straight (a row or a column, one face-connected chain) or stepped.
2. Stepped against straight: the hand saddle with every fiber, or one fiber, tilted by one voxel over its
   length; a single fiber across the middle, straight, tilted by one voxel, and at 45 degrees.
3. Random designs: the errors of designs drawn as the paper's GA draws them (endpoints uniform over the
   grid) against the saddle, the monkey saddle and reachable targets, beside designs from the memetic
   search's prior and from its curvature guide.

Writes OUT.json and prints a summary.

    python bench/landscape.py --out bench/results/landscape.json --device cuda --random 1000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.ga import random_genomes  # noqa: E402
from optim.moves import curvature_need, guided_design, prior_design  # noqa: E402
from sim import FiberPattern, SheetSpec, hand_saddle, simulate  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402
from sim.targets import load_target  # noqa: E402

STEPS = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b]


def quantiles(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    q = np.percentile(x, [0, 10, 50, 90, 100]) if len(x) else [np.nan] * 5
    return {"count": int(len(x)), "min": q[0], "p10": q[1], "median": q[2], "p90": q[3], "max": q[4],
            "mean": float(x.mean()) if len(x) else np.nan}


def straight(fiber) -> bool:
    return fiber[0] == fiber[2] or fiber[1] == fiber[3]


def as_genome(pattern: FiberPattern, k: int) -> np.ndarray:
    g = np.zeros((2, k, 4), np.int64)  # unused slots: the corner point, off the disc
    for face, fibers in enumerate((pattern.top, pattern.bottom)):
        g[face, :len(fibers)] = fibers
    return g


def sensitivity(genomes, spec, device):
    """Per design: errors of every one-endpoint, one-voxel move against the design's own shape."""
    n = spec.diameter_voxels
    batch, owner, kind = [], [], []
    for d, g in enumerate(genomes):
        batch.append(g)
        owner.append(d)
        kind.append("self")
        for face in range(2):
            for f in range(g.shape[1]):
                if not g[face, f].any():
                    continue
                for end in (0, 2):
                    for a, b in STEPS:
                        child = g.copy()
                        child[face, f, end:end + 2] = np.clip(child[face, f, end:end + 2] + [a, b], 0, n - 1)
                        batch.append(child)
                        owner.append(d)
                        kind.append("straight" if straight(g[face, f]) else "stepped")
    result = simulate([genome_to_pattern(g) for g in batch], spec=spec, device=device)
    owner, kind = np.array(owner), np.array(kind)
    out = []
    for d in range(len(genomes)):
        own = result.top[np.flatnonzero((owner == d) & (kind == "self"))[0]]
        rows = {}
        for k in ("straight", "stepped"):
            sel = np.flatnonzero((owner == d) & (kind == k))
            if len(sel):
                rows[k] = quantiles(simulation_error(result.top[sel], own))
        out.append(rows)
    return out, len(batch)


def tilted(spec, device):
    """The hand saddle with fibers tilted by one voxel, and one fiber straight, tilted and diagonal."""
    n = spec.diameter_voxels
    hand = hand_saddle(n)
    tilt = lambda f: (f[0], f[1], f[2], f[3] + 1) if f[1] == f[3] else (f[0], f[1], f[2] + 1, f[3])  # noqa: E731
    designs = {"hand": hand,
               "all tilted": FiberPattern(tuple(map(tilt, hand.top)), tuple(map(tilt, hand.bottom)))}
    for face in ("top", "bottom"):
        for f in range(3):
            fibers = list(getattr(hand, face))
            fibers[f] = tilt(fibers[f])
            designs[f"{face} {f} tilted"] = FiberPattern(**{**hand.to_dict(), face: [list(x) for x in fibers]})
    c = n // 2
    designs["one straight"] = FiberPattern(top=((0, c, n - 1, c),))
    designs["one tilted"] = FiberPattern(top=((0, c, n - 1, c + 1),))
    designs["one 1-in-5"] = FiberPattern(top=((0, c - n // 10, n - 1, c + n // 10),))
    designs["one diagonal"] = FiberPattern(top=((0, 0, n - 1, n - 1),))
    result = simulate(list(designs.values()), spec=spec, device=device)
    hand_top = result.top[0]
    out = {}
    for k, name in enumerate(designs):
        top = result.top[k]
        out[name] = {"error_vs_hand": float(simulation_error(top, hand_top)),
                     "height_span_mm": float((np.nanmax(top) - np.nanmin(top)) * 1e3)}
    return out, len(designs)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--random", type=int, default=1000, help="random designs scored against every target")
    ap.add_argument("--designs", type=int, default=4, help="random designs whose one-voxel moves are scored")
    ap.add_argument("--seed", type=int, default=31337)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    n = spec.diameter_voxels
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    report = {"device": args.device, "diameter": n}

    randoms = random_genomes(rng, args.designs, 5, n)
    sens, sheets = sensitivity([as_genome(hand_saddle(n), 5), *randoms], spec, args.device)
    report["sensitivity"] = {"hand_saddle": sens[0], "random": sens[1:]}
    report["tilted"], more = tilted(spec, args.device)
    sheets += more

    targets = {"saddle": (load_target("saddle", spec, device=args.device), 5),
               "monkey_saddle": (load_target("monkey_saddle", spec, device=args.device), 7)}
    reach = random_genomes(rng, 3, 5, n)
    reach_tops = simulate([genome_to_pattern(g) for g in reach], spec=spec, device=args.device).top
    for r, top in enumerate(reach_tops):
        targets[f"reachable{r}"] = (top, 5)
    report["random_designs"] = {}
    for k in sorted({k for _, k in targets.values()}):
        uniform = random_genomes(rng, args.random, k, n)
        prior = np.stack([prior_design(rng, k, n) for _ in range(args.random // 4)])
        tops_u = simulate([genome_to_pattern(g) for g in uniform], spec=spec, device=args.device).top
        tops_p = simulate([genome_to_pattern(g) for g in prior], spec=spec, device=args.device).top
        sheets += len(uniform) + len(prior)
        for name, (target, kk) in targets.items():
            if kk != k:
                continue
            guide = curvature_need(target, None, spec.voxel_size_m)
            guided = np.stack([guided_design(rng, guide, k, n) for _ in range(args.random // 4)])
            tops_g = simulate([genome_to_pattern(g) for g in guided], spec=spec, device=args.device).top
            sheets += len(guided)
            report["random_designs"][name] = {
                "fibers_per_face": k,
                "uniform": quantiles(simulation_error(tops_u, target)),
                "prior": quantiles(simulation_error(tops_p, target)),
                "guided": quantiles(simulation_error(tops_g, target))}
    report["sheets"] = sheets
    report["wall_s"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1, default=float))

    print(f"landscape on the {n}-voxel sheet, {sheets} sheets, {report['wall_s']:.0f} s on {args.device}")
    print("one-voxel endpoint moves (error vs the design's own shape): median / p90 / max")
    for name, rows in [("hand saddle", sens[0])] + [(f"random {d}", s) for d, s in enumerate(sens[1:])]:
        for kind, q in rows.items():
            print(f"  {name:<12} {kind:<9} n={q['count']:<4} {q['median']:7.2%} {q['p90']:7.2%} {q['max']:7.2%}")
    print("tilts: error vs the hand saddle, height span")
    for name, row in report["tilted"].items():
        print(f"  {name:<16} {row['error_vs_hand']:7.2%} {row['height_span_mm']:6.2f} mm")
    print("random designs: min / p10 / median  (uniform | prior | guided)")
    for name, row in report["random_designs"].items():
        cells = " | ".join(f"{row[w]['min']:6.1%} {row[w]['p10']:6.1%} {row[w]['median']:6.1%}"
                           for w in ("uniform", "prior", "guided"))
        print(f"  {name:<14} {cells}")


if __name__ == "__main__":
    main()
