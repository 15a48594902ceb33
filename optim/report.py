"""``fibersheet report``: the paper's Tables I-III for one or more run folders, beside the paper's numbers."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

from sim import FiberPattern
from sim.metrics import hausdorff_distance

from .evaluate import genome_to_pattern
from .ga import random_genomes
from .run import read_config

PAPER = {
    "saddle": {"mean": 0.0312, "best": 0.0279, "hausdorff": 8.23, "per_design": [0.0337, 0.0279, 0.0319]},
    "monkey_saddle": {"mean": 0.1113, "best": 0.1016, "hausdorff": 12.95, "per_design": [0.1157, 0.1166, 0.1016]},
}
PAPER_RANDOM = {5: 17.98, 7: 16.33}


def pairwise_hausdorff(patterns, n):
    """{face: matrix (D, D)} of Eq. 3 between designs' fiber masks; NaN where a mask is empty."""
    out = {}
    for face in ("top", "bottom"):
        masks = [p.mask(face, n) for p in patterns]
        d = np.full((len(masks), len(masks)), np.nan)
        for a, b in itertools.product(range(len(masks)), repeat=2):
            if masks[a].any() and masks[b].any():
                d[a, b] = hausdorff_distance(masks[a], masks[b])
        out[face] = d
    return out


def mean_offdiagonal(matrices) -> float:
    vals = [m[np.triu_indices(len(m), 1)] for m in matrices.values()]
    vals = np.concatenate(vals)
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if len(vals) else float("nan")


def random_control(k: int, n: int = 50, count: int = 36, seed: int = 0) -> float:
    """Mean pairwise Hausdorff distance, both faces, of ``count`` random k-fiber-per-face patterns."""
    rng = np.random.default_rng(seed)
    patterns = [genome_to_pattern(g) for g in random_genomes(rng, count, k, n)]
    return mean_offdiagonal(pairwise_hausdorff(patterns, n))


def _table(matrix, fmt="{:.1f}"):
    d = len(matrix)
    rows = ["| | " + " | ".join(f"Design {j + 1}" for j in range(d)) + " |", "|---" * (d + 1) + "|"]
    for i in range(d):
        cells = [fmt.format(matrix[i, j]) if j >= i and np.isfinite(matrix[i, j]) else "-" for j in range(d)]
        rows.append(f"| Design {i + 1} | " + " | ".join(cells) + " |")
    return rows


def report(run_dirs, seed: int = 0) -> str:
    lines = ["# Reproduction report", ""]
    fibers_seen = set()
    for run in map(Path, run_dirs):
        config = read_config(run)
        best = json.loads((run / "best.json").read_text())
        target, n = config["target"], config["sheet"]["diameter_voxels"]
        k = config["search"]["fibers_per_face"]
        fibers_seen.add(k)
        errors = [d["error"] for d in best["designs"]]
        paper = PAPER.get(target, {})
        lines += [f"## {target} ({run})", "",
                  f"{len(errors)} trial(s), population {config['search']['population']}, "
                  f"{config['search']['generations']} generations, {k} fibers per face, {n}-voxel sheet, "
                  f"{best['evaluations']} simulated sheets, device {config['device']}.", "",
                  "| Design | Simulation error | Paper |", "|---|---|---|"]
        for t, e in enumerate(errors):
            ref = paper.get("per_design", [])
            lines.append(f"| {t + 1} | {e:.2%} | {ref[t]:.2%} |" if t < len(ref) else f"| {t + 1} | {e:.2%} | |")
        lines.append(f"| mean | {np.mean(errors):.2%} | {paper['mean']:.2%} |" if paper else
                     f"| mean | {np.mean(errors):.2%} | |")
        lines.append(f"| best | {np.min(errors):.2%} | {paper['best']:.2%} |" if paper else
                     f"| best | {np.min(errors):.2%} | |")
        patterns = [FiberPattern.from_dict({f: d[f] for f in ("top", "bottom")}, n) for d in best["designs"]]
        if len(patterns) > 1:
            h = pairwise_hausdorff(patterns, n)
            for face in ("top", "bottom"):
                lines += ["", f"Hausdorff distances, {face} surface:", ""] + _table(h[face])
            ours = mean_offdiagonal(h)
            ref = f" (paper: {paper['hausdorff']})" if paper else ""
            lines += ["", f"Mean pairwise Hausdorff distance: **{ours:.2f}**{ref}", ""]
        lines.append("")
    lines += ["## Random control", "", "36 random patterns with endpoints uniform over the 50x50 grid; mean "
              "pairwise Hausdorff distance over both surfaces.", "", "| fibers per face | ours | paper |",
              "|---|---|---|"]
    for k in sorted(fibers_seen | {5, 7}):
        ref = PAPER_RANDOM.get(k)
        lines.append(f"| {k} | {random_control(k, seed=seed):.2f} | {ref if ref else ''} |")
    return "\n".join(lines) + "\n"
