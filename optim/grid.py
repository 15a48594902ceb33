"""The cells of a comparison: every (target, method) pair, or every (target, method, seed), in a run folder of its own.

A comparison folder OUT holds:
    grid.json               the grid's settings; rerunning compare with the same settings continues it
    TARGET/METHOD/          a cell with every seed as trials side by side (plain ``compare``), or
    TARGET/METHOD/seedS/    a cell per seed (``compare --ray``, where each cell is a task of its own)
Each cell folder is an ``evolve`` or ``train`` run folder plus cell.json: where it runs or ran, and
"complete" once it has finished. A rerun skips complete cells and resumes the others from their
checkpoints, in the layout the comparison was started with.

Seed s of a comparison is trial s of seed 0's streams (``SearchConfig.first_trial``, ``train``'s
``first_seed``), and a trial depends on nothing but its own stream, so the two layouts give the same
designs and errors. Only wall times differ; and for the methods whose repeats are not simulated again
(all but the memetic search and RL), a cell of several seeds records its evaluations summed over them,
so its error curve's x is their mean per seed rather than each seed's own count.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.targets import NAMES, load_target

from .methods import paper_fibers
from .run import CELL_FILE, write_json

METHODS = ("memetic", "ga", "cmaes", "afpo", "ppo", "ngopt", "memetic-masks")
# Sheets per generation: the paper's 20 for its GA and the methods compared with it; the batched methods
# take larger generations, which cost a GPU about as much time as one sheet.
POPULATION = {"ga": 20, "cmaes": 20, "afpo": 20, "memetic": 48, "ngopt": 48, "memetic-masks": 48}
# "memetic-masks": the memetic search whose first generation starts from a mask net's decodes (--masks).
SEARCH = {"memetic-masks": "memetic"}


class GridError(ValueError):
    """A comparison that cannot start or go on; the message says why and what to do."""


@dataclass(frozen=True, kw_only=True)
class GridSettings:
    """What a comparison computes; a rerun must ask for the same to continue it (the device may change).

    targets: names ("saddle", "monkey_saddle") or absolute paths of .npy height maps (n x n, metres).
    budget: simulated sheets per seed. population: None for each method's own (POPULATION), else the GA's
    population, the others' scaled alike. per_seed: a cell per seed, else one per target and method.
    masks: the mask net (an absolute path) that starts method memetic-masks, and masks_sha256 its file's
    digest; decodes: how many of its decodes (None: ``optim.inverse.default_decodes``); decode_swaps: the
    catalog lines tried in each fitted decode's fibers' place (None: ``optim.inverse.SWAPS``).
    """

    targets: tuple[str, ...]
    methods: tuple[str, ...]
    budget: int
    seeds: int
    population: int | None = None
    spec: SheetSpec = SheetSpec()
    relax: RelaxConfig = RelaxConfig()
    per_seed: bool = False
    masks: str | None = None
    masks_sha256: str | None = None
    decodes: int | None = None
    decode_swaps: int | None = None

    def to_dict(self) -> dict:
        return {"targets": list(self.targets), "methods": list(self.methods), "budget": self.budget,
                "seeds": self.seeds, "population": self.population, "sheet": self.spec.to_dict(),
                "relax": self.relax.to_dict(), "per_seed": self.per_seed, "masks": self.masks,
                "masks_sha256": self.masks_sha256, "decodes": self.decodes, "decode_swaps": self.decode_swaps}


@dataclass(frozen=True, kw_only=True)
class Cell:
    """One run folder of a comparison: ``seeds`` seeds of one method on one target, from ``first_seed`` on."""

    target: str
    name: str
    method: str
    first_seed: int
    seeds: int
    folder: Path

    @property
    def label(self) -> str:
        if self.seeds == 1:
            return f"{self.name} {self.method} seed {self.first_seed}"
        return f"{self.name} {self.method} ({self.seeds} seeds)"


def mask_starts(settings: GridSettings, k: int, population: int):
    """The ``MaskStarts`` of method memetic-masks for a target of ``k`` fibers a face, checked against the
    sheet, ``k`` and the population; the same decodes (seed 0) for every seed, in either layout."""
    from .inverse import asked_starts

    starts = asked_starts(settings.masks, population, 0, settings.decodes, settings.decode_swaps)
    starts.check(settings.spec.diameter_voxels, k, population)
    if settings.masks_sha256 is not None and starts.sha256 != settings.masks_sha256:
        raise GridError(f"the mask net {settings.masks} has changed since this comparison began (another "
                        "training wrote it); restore it, or start a new comparison in another --out")
    return starts


def target_name(target: str) -> str:
    return Path(target).stem if str(target).endswith(".npy") else str(target)


def repeated(items) -> list:
    """The items that occur more than once, sorted."""
    items = list(items)
    return sorted({x for x in items if items.count(x) > 1})


def check_methods(methods) -> list[str]:
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    if repeated(methods):
        raise GridError(f"methods {repeated(methods)} are listed more than once; name each method once")
    return list(methods)


def search_size(method: str, settings: GridSettings) -> tuple[int, int]:
    """(population, generations) of an optimizer so that a seed spends at most ``budget`` sheets."""
    base = POPULATION[method]
    population = base if settings.population is None else settings.population * base // 20
    if settings.budget < population:
        raise GridError(f"budget {settings.budget} is below one generation ({population} sheets) for {method}")
    from .methods import generations_for

    return population, generations_for(method, population, settings.budget)


def make_settings(targets, methods, budget: int, seeds: int, population: int | None = None,
                  spec: SheetSpec = SheetSpec(), relax: RelaxConfig = RelaxConfig(),
                  per_seed: bool = False, masks=None, decodes: int | None = None,
                  decode_swaps: int | None = None) -> GridSettings:
    """The grid's settings, checked before any cell runs, so that a mistake every cell would make stops
    the comparison at once: unknown methods or targets, a budget below a generation, a missing extra, a
    mask net that does not fit the sheet or a target's fiber count."""
    methods = check_methods(methods)
    if "memetic-masks" in methods and masks is None:
        raise GridError("method memetic-masks needs --masks FILE: a mask net (masks_seed0.pt from fibersheet masks)")
    if masks is not None and "memetic-masks" not in methods:
        raise GridError("--masks starts method memetic-masks only: add memetic-masks to --methods")
    if decodes is not None and masks is None:
        raise GridError("--decodes needs --masks: the mask net whose decodes start memetic-masks")
    if decode_swaps is not None and masks is None:
        raise GridError("--decode-swaps needs --masks: the mask net whose decodes start memetic-masks")
    if not isinstance(seeds, int) or seeds < 1:
        raise GridError(f"seeds must be a positive integer, got {seeds!r}")
    if not isinstance(budget, int) or budget < 1:
        raise GridError(f"budget must be a positive number of sheets, got {budget!r}")
    resolved = []
    for target in targets:
        target = str(target)
        if target.endswith(".npy"):
            load_target(target, spec)  # its shape and values, without simulating anything
            target = str(Path(target).resolve())  # a task may run in another folder, or on another node
        elif target not in NAMES:
            load_target(target, spec)  # the TargetError that names the choices
        resolved.append(target)
    if repeated(resolved):
        raise GridError(f"targets {[target_name(t) for t in repeated(resolved)]} are listed more than once; name "
                        "each target once")
    twice = repeated([target_name(t) for t in resolved])
    if twice:
        raise GridError(f"targets {twice} would share a folder (two .npy files of one name); rename one")
    settings = GridSettings(targets=tuple(resolved), methods=tuple(methods), budget=budget, seeds=seeds,
                            population=population, spec=spec, relax=relax, per_seed=per_seed,
                            masks=None if masks is None else str(Path(masks).resolve()), decodes=decodes,
                            decode_swaps=decode_swaps)
    for m in methods:
        if m == "ppo":
            try:
                import stable_baselines3  # noqa: F401
            except ImportError:
                raise GridError('method ppo needs stable-baselines3: pip install -e ".[rl]"') from None
        else:
            from .methods import make_method

            population_m, generations = search_size(m, settings)
            make_method(SEARCH.get(m, m), fibers_per_face=5, population=population_m, generations=generations,
                        trials=1)
            if m == "memetic-masks":
                from .inverse import file_sha256

                for target in resolved:
                    try:
                        mask_starts(settings, paper_fibers(target), population_m)
                    except ValueError as exc:
                        raise GridError(f"memetic-masks on {target_name(target)}: {exc}") from None
                settings = replace(settings, masks_sha256=file_sha256(settings.masks))
    return settings


def open_grid(out: Path, settings: GridSettings) -> GridSettings:
    """Start the comparison in ``out``, or continue the one there if it has the same settings; returns the
    settings to run, in the layout (cell per seed or not) that the folder was started with."""
    out = Path(out)
    path = out / "grid.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        asked = json.loads(json.dumps(settings.to_dict()))  # as JSON has it: lists, not tuples
        diff = [k for k in asked if k != "per_seed" and saved.get(k) != asked[k]]
        if diff:
            what = "; ".join(f"{k}: {saved.get(k)!r} there, {asked[k]!r} asked" for k in diff)
            raise GridError(f"{out} holds a comparison with other settings ({what}); rerun it with the same "
                            "settings to continue it, or choose another --out")
        return replace(settings, per_seed=bool(saved["per_seed"]))
    if out.exists() and any(out.iterdir()):
        raise GridError(f"{out} is not empty and holds no comparison (no grid.json); choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, settings.to_dict())
    return settings


def plan(out: Path, settings: GridSettings) -> list[Cell]:
    """Every cell, target by target and method by method (and seed by seed)."""
    out = Path(out).resolve()
    cells = []
    for target in settings.targets:
        name = target_name(target)
        for m in settings.methods:
            if settings.per_seed:
                cells += [Cell(target=target, name=name, method=m, first_seed=s, seeds=1,
                               folder=out / name / m / f"seed{s}") for s in range(settings.seeds)]
            else:
                cells.append(Cell(target=target, name=name, method=m, first_seed=0, seeds=settings.seeds,
                                  folder=out / name / m))
    return cells


def read_cell(cell: Cell) -> dict:
    path = cell.folder / CELL_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def is_complete(cell: Cell) -> bool:
    return read_cell(cell).get("state") == "complete"


def progress_so_far(cell: Cell) -> str | None:
    """What a killed cell has kept, for the line that says it resumes; None where it has nothing."""
    if cell.method == "ppo":
        state = cell.folder / "rl_state.json"
        done = sorted(cell.folder.glob("model_seed*.done"))
        if not state.is_file() and not done:
            return None
        sheets = json.loads(state.read_text())["sheets"] if state.is_file() else 0
        return f"{len(done)} seed(s) finished, the next from sheet {sheets}" if done else f"from sheet {sheets}"
    if not (cell.folder / "checkpoint.pkl").is_file():
        return None
    timing = cell.folder / "timing.json"
    generations = len(json.loads(timing.read_text())) if timing.is_file() else 0
    return f"after generation {generations - 1}"


def run_cell(cell: Cell, settings: GridSettings, device: str, progress: bool = True, grid: Path | None = None,
             report=None) -> dict:
    """Run one cell to its end, resuming from its checkpoint, or skip it if it is complete; returns
    {"cell", "state": "skipped" | "done", "wall_s"}. ``report(event)`` hears when it starts (with where it
    runs and what it resumes from). An exception is recorded in cell.json (with its traceback) and raised.

    grid: the comparison's folder, checked first: a task on another node must see the same folder.
    """
    if grid is not None and not (Path(grid) / "grid.json").is_file():
        raise GridError(f"{grid}/grid.json is not visible on {socket.gethostname()}: --out must be a folder that "
                        "every node of the cluster shares with the machine that runs compare")
    if grid is not None and cell.method == "memetic-masks" and not Path(settings.masks).is_file():
        raise GridError(f"the mask net {settings.masks} is not visible on {socket.gethostname()}: --masks must be "
                        "a file on storage that every node of the cluster shares")
    if is_complete(cell):
        return {"cell": cell.label, "state": "skipped", "wall_s": 0.0}
    resumed = progress_so_far(cell)
    if resumed is None and cell.folder.exists() and cell.method != "ppo":
        shutil.rmtree(cell.folder)  # killed before its first checkpoint: nothing in it to keep
    cell.folder.mkdir(parents=True, exist_ok=True)
    where = {"host": socket.gethostname(), "pid": os.getpid(), "device": device}
    write_json(cell.folder / CELL_FILE, {"state": "running", **where, "started": time.time()})
    if report is not None:
        report({"event": "started", "cell": cell.label, "resumed": resumed, **where})
    t0 = time.perf_counter()
    try:
        _run(cell, settings, device, progress, resume=resumed is not None)
    except Exception as exc:
        write_json(cell.folder / CELL_FILE, {"state": "failed", **where, "error": f"{type(exc).__name__}: {exc}",
                                               "traceback": traceback.format_exc()})
        raise
    wall = time.perf_counter() - t0
    write_json(cell.folder / CELL_FILE, {"state": "complete", **where, "wall_s": wall})
    return {"cell": cell.label, "state": "done", "wall_s": wall}


def _run(cell: Cell, settings: GridSettings, device: str, progress: bool, resume: bool):
    k = paper_fibers(cell.target)
    if cell.method == "ppo":
        from .rl import train

        train(cell.folder, cell.target, budget=settings.budget, seeds=cell.seeds, first_seed=cell.first_seed,
              fibers_per_face=k, spec=settings.spec, relax=settings.relax, device=device, progress=progress,
              label=f"{cell.name} ppo", resume=True)
        return
    from .methods import MASKS_SEARCH, make_method
    from .run import evolve

    population, generations = search_size(cell.method, settings)
    extra, starts = {}, None
    if cell.method == "memetic-masks":
        extra, starts = MASKS_SEARCH, mask_starts(settings, k, population)
    method = make_method(SEARCH.get(cell.method, cell.method), fibers_per_face=k, population=population,
                         generations=generations, trials=cell.seeds, seed=0, first_trial=cell.first_seed, **extra)
    evolve(cell.folder, cell.target, method, settings.spec, settings.relax, device, resume=resume,
           budget=settings.budget * cell.seeds, progress=progress, label=cell.label, starts=starts)


def curves(history) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per trial of a run's history, in trial order: (sheets simulated for it, best error so far) arrays."""
    trials = sorted({r["trial"] for r in history})
    out = []
    for t in trials:
        rows = [r for r in history if r["trial"] == t]
        per_trial = [r.get("trial_evaluations", r["evaluations"] / len(trials)) for r in rows]
        out.append((np.array(per_trial, float), np.minimum.accumulate([r["best_error"] for r in rows])))
    return out


def search_seconds(folder: Path) -> float:
    """Time a run spent searching, over every session that worked on it (timing.json; train's own)."""
    timing = folder / "timing.json"
    if timing.is_file():
        return float(sum(r["wall_s"] for r in json.loads(timing.read_text())))
    best = json.loads((folder / "best.json").read_text())
    return float(sum(d.get("train_wall_s", 0.0) for d in best["designs"]))


def collect(cells: list[Cell], settings: GridSettings) -> tuple[list[dict], dict]:
    """The table's rows and each (target, method)'s curves, read from the cell folders. A (target, method)
    with a cell that is not complete has no row."""
    rows, all_curves = [], {}
    groups: dict[tuple[str, str], list[Cell]] = {}
    for cell in cells:
        groups.setdefault((cell.name, cell.method), []).append(cell)
    for (name, method), group in groups.items():
        if not all(is_complete(c) for c in group):
            continue
        errors, evaluations, wall, cur = [], 0, 0.0, []
        for cell in sorted(group, key=lambda c: c.first_seed):
            best = json.loads((cell.folder / "best.json").read_text())
            errors += [d["error"] for d in best["designs"]]
            evaluations += int(best["evaluations"])
            wall += search_seconds(cell.folder)
            cur += curves(json.loads((cell.folder / "history.json").read_text()))
        errors = np.array(errors, float)
        # A seed whose sheets all diverged has an infinite error: the mean says so, and the spread is undefined.
        std = float(errors.std()) if np.isfinite(errors).all() else float("nan")
        folder = group[0].folder.parent if settings.per_seed else group[0].folder
        rows.append({"method": method, "target": name, "seeds": settings.seeds, "budget_per_seed": settings.budget,
                     "evaluations": evaluations, "mean_error": float(errors.mean()),
                     "best_error": float(errors.min()), "std_error": std, "errors": errors.tolist(),
                     "wall_s": wall, "folder": str(folder), "runs": [str(c.folder) for c in group]})
        all_curves[(name, method)] = cur
    return rows, all_curves
