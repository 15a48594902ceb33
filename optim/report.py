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
from .methods import paper_fibers
from .run import read_config

PAPER = {
    "saddle": {"mean": 0.0312, "best": 0.0279, "hausdorff": 8.23, "per_design": [0.0337, 0.0279, 0.0319]},
    "monkey_saddle": {"mean": 0.1113, "best": 0.1016, "hausdorff": 12.95, "per_design": [0.1157, 0.1166, 0.1016]},
}
PAPER_RANDOM = {5: 17.98, 7: 16.33}
# The best error any method has reached on the paper's 50-voxel sheet with the paper's fiber counts, and
# with how many sheets (bench/NOTES.md, "The floor"): an upper bound on what this physics allows.
FLOOR = {
    "saddle": {"error": 0.0,
               "how": "the hand design, which the default memetic search simulates in its first generation "
                      "among the target's even lattices; before them 0.79 % with population 96 and 22,464 sheets"},
    "monkey_saddle": {"error": 0.2910, "how": "the default memetic search, best of 5 seeds x 2,400 sheets"},
}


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


class ReportError(ValueError):
    """Run folders that the report cannot read; the message names each one and says why."""


# The paper's protocol (§II.D, §III): what its Tables I-III were made with.
PROTOCOL = {"method": "ga", "population": 20, "generations": 120, "trials": 3, "diameter_voxels": 50}


def read_run(run: Path) -> dict:
    """One finished run folder of evolve or train, in the report's terms; a ReportError says why not."""
    from sim import SheetSpec

    if not run.is_dir():
        raise ReportError(f"{run}: not a finished run folder (no such folder)")
    if not (run / "best.json").is_file() and seed_runs(run):
        return read_seeds(run, seed_runs(run))
    missing = [name for name in ("config.json", "best.json") if not (run / name).is_file()]
    if missing:
        raise ReportError(f"{run}: not a finished run folder (no {' or '.join(missing)})")
    try:
        config, best = read_config(run), json.loads((run / "best.json").read_text())
        designs = best["designs"]
        sheet = config.get("sheet") or {"diameter_voxels": config["diameter_voxels"]}
        spec = SheetSpec.from_dict(sheet)
        if "algo" in config:  # fibersheet train: one policy per seed, every simulated sheet counted
            search = {"method": config["algo"], "fibers_per_face": config["fibers_per_face"],
                      "trials": config.get("seeds", len(designs)), "budget": config.get("budget")}
        else:
            search = {"method": config.get("method", "ga"), **config["search"]}
        patterns = [FiberPattern.from_dict({f: d[f] for f in ("top", "bottom")}, spec.diameter_voxels)
                    for d in designs]
    except (KeyError, TypeError, ValueError) as exc:  # JSON that is not a run of ours
        raise ReportError(f"{run}: cannot read its config.json/best.json as a run of evolve or train "
                          f"({type(exc).__name__}: {exc})") from None
    return {"run": run, "target": config["target"], "spec": spec, "search": search, "patterns": patterns,
            "errors": [d["error"] for d in designs], "errors_eq1": [d.get("error_eq1") for d in designs],
            "evaluations": best["evaluations"], "generations_run": best.get("generations"),
            "device": config.get("device", "cpu"),
            "align": config["scoring"].get("align"), "stopped": _stopped(run), "starts": config.get("starts")}


def _stopped(run: Path) -> str | None:
    """Why a run ended before its generations ("exact": every trial matched the target), from status.json."""
    try:
        return json.loads((run / "status.json").read_text()).get("stopped")
    except (OSError, ValueError, AttributeError):
        return None


def seed_runs(run: Path) -> list[Path]:
    """The seed folders (seed0, seed1, ...) of a method folder of ``compare --ray``, in seed order."""
    found = [p for p in run.glob("seed*") if p.name[4:].isdigit() and (p / "best.json").is_file()]
    return sorted(found, key=lambda p: int(p.name[4:]))


def expand(run_dirs) -> list[Path]:
    """The run folders to report: a compare folder (compare.json) stands for each of its method folders;
    a method folder of ``compare --ray`` holds a folder per seed, reported together as one run."""
    out = []
    for run in map(Path, run_dirs):
        if (run / "compare.json").is_file():
            out += sorted({p.parent for p in run.glob("*/*/best.json")}
                          | {p.parent.parent for p in run.glob("*/*/seed*/best.json")})
        else:
            out.append(run)
    return out


def read_seeds(run: Path, seeds: list[Path]) -> dict:
    """A method folder of ``compare --ray``: its seed folders' runs as one, their designs in seed order."""
    parts = [read_run(p) for p in seeds]
    info = dict(parts[0], run=run)
    info["search"] = {**parts[0]["search"], "trials": len(parts)}
    info["search"].pop("first_trial", None)
    for key in ("patterns", "errors", "errors_eq1"):
        info[key] = [x for part in parts for x in part[key]]
    info["evaluations"] = sum(part["evaluations"] for part in parts)
    return info


def protocol_gaps(info: dict) -> list[str]:
    """How a run departs from the paper's protocol, each as 'what (paper: what)'; empty if it follows it."""
    from sim import SheetSpec

    s, n = info["search"], info["spec"].diameter_voxels
    gaps = []
    if s["method"] != PROTOCOL["method"]:
        gaps.append(f"method {s['method']} (paper: its GA)")
    for key, label in (("population", "population"), ("generations", "generations"), ("trials", "trials")):
        if key in s and s[key] != PROTOCOL[key]:
            gaps.append(f"{label} {s[key]} (paper: {PROTOCOL[key]})")
    if info.get("starts"):
        gaps.append(f"a first generation started from {info['starts']['decodes']} decodes of the mask net "
                    f"{info['starts']['masks']} (paper: random designs)")
    if n != PROTOCOL["diameter_voxels"]:
        gaps.append(f"{n}-voxel sheet (paper: 50)")
    if info["spec"] != SheetSpec(diameter_voxels=n):
        gaps.append("other sheet settings than the paper's (see config.json)")
    fibers = paper_fibers(info["target"])
    if s["fibers_per_face"] != fibers:
        gaps.append(f"{s['fibers_per_face']} fibers per face (paper: {fibers})")
    return gaps


def report(run_dirs, seed: int = 0) -> str:
    runs, unreadable = [], []
    for run in expand(run_dirs):
        try:
            runs.append(read_run(run))
        except ReportError as exc:
            unreadable.append(str(exc))
    if unreadable:
        raise ReportError("cannot report these folders:\n  " + "\n  ".join(unreadable))
    lines = ["# Reproduction report", ""]
    fibers_seen = set()
    for info in runs:
        run, target, n, s = info["run"], info["target"], info["spec"].diameter_voxels, info["search"]
        k = s["fibers_per_face"]
        fibers_seen.add(k)
        errors = info["errors"]
        paper = PAPER.get(target, {})
        gaps = protocol_gaps(info)
        if "population" in s:
            ran = info["generations_run"] or s["generations"]
            # A budget or a kill may stop a run before the generations it was started with.
            why = "; stopped at an exact match of the target" if info.get("stopped") == "exact" else ""
            planned = f" (of {s['generations']} planned{why})" if ran != s["generations"] else ""
            how = f"population {s['population']}, {ran} generation{'' if ran == 1 else 's'}{planned}"
            if info.get("starts"):
                how += f", started from {info['starts']['decodes']} decodes of a mask net"
                if info["starts"].get("swaps"):
                    how += f" (each fitted and swapped, {info['starts']['swaps']} lines a fiber)"
                if info["starts"].get("restarts"):
                    how += f" (and its first {info['starts']['restarts']} restarts from more)"
        else:
            how = f"{s['method']} policies, {s.get('budget')} simulated sheets per seed"
        lines += [f"## {target} ({run})", "",
                  f"{len(errors)} trial(s), {how}, {k} fibers per face, {n}-voxel sheet, "
                  f"{info['evaluations']} simulated sheets, device {info['device']}.", ""]
        if paper and gaps:
            lines += [f"**Not the paper's protocol**: {'; '.join(gaps)}. The paper's numbers stand beside "
                      "these for orientation only; they are not a like-for-like comparison.", ""]
        if target == "saddle":
            lines += ["The saddle target is the simulated shape of the paper's hand design itself, so the hand "
                      "design scores 0 % on it; the errors here and in the paper are of designs searched "
                      "against that shape.", ""]
        aligned = info["align"] is not None
        if aligned:
            lines += ["A user's target: the error is Eq. 1 after the least-squares offset and tilt between "
                      "sheet and target are removed; the literal Eq. 1 is given beside it.", "",
                      "| Design | Simulation error | Literal Eq. 1 |", "|---|---|---|"]
            for t, (e, e1) in enumerate(zip(errors, info["errors_eq1"])):
                lines.append(f"| {t + 1} | {e:.2%} | {'' if e1 is None else f'{e1:.2%}'} |")
        else:
            lines += ["| Design | Simulation error | Paper |", "|---|---|---|"]
            for t, e in enumerate(errors):
                ref = paper.get("per_design", [])
                lines.append(f"| {t + 1} | {e:.2%} | {ref[t]:.2%} |" if t < len(ref) else f"| {t + 1} | {e:.2%} | |")
        lines.append(f"| mean | {np.mean(errors):.2%} | {paper['mean']:.2%} |" if paper else
                     f"| mean | {np.mean(errors):.2%} | |")
        lines.append(f"| best | {np.min(errors):.2%} | {paper['best']:.2%} |" if paper else
                     f"| best | {np.min(errors):.2%} | |")
        floor = FLOOR.get(target)
        if floor and n == 50 and k == paper_fibers(target) and not aligned:
            lines += ["", f"The best error any method has reached for this target on this sheet: "
                          f"{floor['error']:.2%} ({floor['how']}; bench/NOTES.md)."]
        patterns = info["patterns"]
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
