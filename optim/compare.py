"""``fibersheet compare``: every method on every target with the same budget of simulated sheets.

The comparison is a grid of cells (``optim.grid``), each a run folder of its own: one per target and
method with the seeds as trials side by side (one simulator batch holds every seed's sheets), or with
``ray``, one per target, method and seed, each a Ray task (``optim.cluster``). The budget holds per seed;
RL counts every sheet it simulates, training included. A rerun skips the cells that finished and resumes
the others from their checkpoints; a cell that fails does not stop the others. The table and the plots
are built from the cell folders, so they are the same whichever way the cells ran.
"""

from __future__ import annotations

import json
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec

from .grid import collect, is_complete, make_settings, open_grid, plan, run_cell


@dataclass
class Comparison:
    """What a comparison ended with: the table's rows (compare.json), the cells that failed ({"cell",
    "folder", "error"}), how many cells ran now and how many were complete before, the wall time, and
    whether a cell holds one seed (TARGET/METHOD/seedS/) or all of them (TARGET/METHOD/)."""

    rows: list
    failures: list
    ran: int
    skipped: int
    wall_s: float
    per_seed: bool


class Reporter:
    """Lines on stderr as cells start, finish and fail, and the grid's tally; a bar over the cells with Ray."""

    def __init__(self, total: int, enabled: bool, bar: bool):
        from tqdm import tqdm

        self.total, self.enabled = total, enabled
        self.done = self.failed = 0
        self.running: set[str] = set()
        self.bar = tqdm(total=total, desc="grid", unit="cell", disable=not (enabled and bar), file=sys.stderr)

    def write(self, line: str):
        if self.enabled:
            self.bar.write(line, file=sys.stderr)  # above the bar, which stays at the bottom

    def __call__(self, event: dict):
        kind, cell = event["event"], event["cell"]
        if kind == "started":
            self.running.add(cell)
            how = f", resuming {event['resumed']}" if event.get("resumed") else ""
            self.write(f"{cell}: started on {event['host']} (pid {event['pid']}, {event['device']}){how}")
        elif kind == "skipped":
            self.done += 1
            self.write(f"{cell}: finished before, skipped")
        elif kind == "done":
            self.done += 1
            self.write(f"{cell}: done ({event['wall_s']:.1f} s)")
        elif kind == "failed":
            self.failed += 1
            self.write(f"{cell}: FAILED: {event['error']}")
        if kind != "started":
            self.running.discard(cell)
            self.bar.update(1)
            if self.bar.disable:  # without the bar, a line says how far the grid has come
                self.write(f"grid: {self.done}/{self.total} cells done, {self.failed} failed")
        self.bar.set_postfix(running=len(self.running), failed=self.failed)

    def close(self):
        self.bar.close()


def compare(out: Path, targets, methods, budget: int, seeds: int, population: int | None = None, spec=SheetSpec(),
            relax=RelaxConfig(), device="cpu", progress=True, ray=None, masks=None,
            decodes: int | None = None, decode_swaps: int | None = None) -> Comparison:
    """Run (or continue) the comparison in ``out``; ``ray``: None to run the cells here one after another,
    or an ``optim.cluster.RayOptions`` to run a cell per seed as Ray tasks (on a rerun, the cells are
    those the folder was started with); ``masks``, ``decodes``, ``decode_swaps``: the mask net that starts
    method memetic-masks, how many of its decodes, and their swaps (``GridSettings``)."""
    started = time.perf_counter()
    out = Path(out).resolve()
    asked = make_settings(targets, methods, budget, seeds, population, spec, relax, per_seed=ray is not None,
                          masks=masks, decodes=decodes, decode_swaps=decode_swaps)
    if ray is None:
        session = nullcontext()
    else:
        from .cluster import connect, run_on_ray

        session = connect(ray, device)  # how to install Ray, or what the cluster lacks, before any folder is made
    with session:
        settings = open_grid(out, asked)
        cells = plan(out, settings)
        todo = [c for c in cells if not is_complete(c)]
        say = Reporter(len(cells), progress, bar=ray is not None)
        for cell in cells:
            if cell not in todo:
                say({"event": "skipped", "cell": cell.label})
        try:
            if ray is not None:
                failures = run_on_ray(todo, settings, device, out, ray, say)
            else:
                failures = run_here(todo, settings, device, progress, say)
        finally:
            say.close()
    rows, all_curves = collect(cells, settings)
    for target in dict.fromkeys(c.name for c in cells):
        shown = {m: all_curves[(target, m)] for m in settings.methods if (target, m) in all_curves}
        if shown:
            plot_target(out / f"{target}.png", target, shown, settings.budget)
    (out / "compare.json").write_text(json.dumps(rows, indent=1))
    (out / "compare.md").write_text(markdown(rows, settings.budget, settings.seeds, settings.spec, failures,
                                             missing(cells, rows, failures)))
    failed_path = out / "failed.json"
    if failures:
        failed_path.write_text(json.dumps(failures, indent=1))
    elif failed_path.exists():
        failed_path.unlink()
    return Comparison(rows=rows, failures=failures, ran=len(todo), skipped=len(cells) - len(todo),
                      wall_s=time.perf_counter() - started, per_seed=settings.per_seed)


def run_here(cells, settings, device: str, progress: bool, say) -> list[dict]:
    """The cells one after another in this process; returns the failures ({"cell", "folder", "error"})."""
    failures = []
    for cell in cells:
        try:
            result = run_cell(cell, settings, device, progress, report=say)
        except Exception as exc:  # recorded in its cell.json with the traceback; the others go on
            error = f"{type(exc).__name__}: {exc}"
            failures.append({"cell": cell.label, "folder": str(cell.folder), "error": error})
            say({"event": "failed", "cell": cell.label, "error": error})
        else:
            say({"event": result["state"], "cell": cell.label, "wall_s": result["wall_s"]})
    return failures


def missing(cells, rows, failures) -> list[str]:
    """The (target, method) pairs without a row, though none of their cells failed now (an interrupted run)."""
    have = {(r["target"], r["method"]) for r in rows}
    failed = {f["cell"] for f in failures}
    return sorted({f"{c.name} {c.method}" for c in cells
                   if (c.name, c.method) not in have and c.label not in failed})


def plot_target(path, name, method_curves, budget):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # here: it takes about a second, which a refused comparison need not pay

    grid = np.linspace(0, budget, 200)
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for k, (m, cur) in enumerate(method_curves.items()):
        stacked = []
        for evals, best in cur:
            idx = np.searchsorted(evals, grid, side="right") - 1
            stacked.append(np.where(idx >= 0, best[np.clip(idx, 0, None)], np.nan))
        stacked = np.array(stacked) * 100
        # Before a method's first generation is done there is nothing to draw (all NaN): leave those out.
        seen = np.isfinite(stacked).any(axis=0)
        stacked = stacked[:, seen]
        mean, lo, hi = np.nanmean(stacked, 0), np.nanmin(stacked, 0), np.nanmax(stacked, 0)
        ax.plot(grid[seen], mean, color=f"C{k}", label=m)
        ax.fill_between(grid[seen], lo, hi, color=f"C{k}", alpha=0.2)
    ax.set_xlabel("simulated sheets (per seed)")
    ax.set_ylabel("best simulation error (%)")
    ax.set_title(f"{name}: mean over seeds, band = min..max")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rows, budget, seeds, spec, failures=(), incomplete=()) -> str:
    lines = ["# Optimizer comparison", "",
             f"Budget {budget} simulated sheets per seed, {seeds} seed(s), {spec.diameter_voxels}-voxel sheet. "
             "wall s: the time its runs spent searching, added up over its run folders.", "",
             "| target | method | mean error | best | std | sheets (all seeds) | wall s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['target']} | {r['method']} | {r['mean_error']:.2%} | {r['best_error']:.2%} | "
                     f"{r['std_error']:.2%} | {r['evaluations']} | {r['wall_s']:.1f} |")
    if failures:
        lines += ["", "## Failed cells", "",
                  "Their target and method have no row. Each cell's cell.json has the traceback (unless its "
                  "process died); rerun the same command to resume them from their checkpoints.", ""]
        lines += [f"- {f['cell']} ({f['folder']}): {f['error']}" for f in failures]
    if incomplete:
        lines += ["", "## Not finished", "", "Rerun the same command to finish: " + ", ".join(incomplete) + "."]
    return "\n".join(lines) + "\n"
