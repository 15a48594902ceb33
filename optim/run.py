"""``fibersheet evolve``: an optimizer run (GA, CMA-ES, AFPO) with a run folder, per-generation checkpoints and resume.

Run folder:
    config.json          every setting, the seed, the package version, the device
    status.json          "running" (resume with --resume) or "complete" ("stopped": "exact" if it matched exactly)
    checkpoint.pkl       the state after the last finished generation
    history.csv/.json    per trial and generation: best and mean error, evaluations so far
    best.json            each trial's best design (fiber JSON form) with its error
    best_heights.npz     target and each trial's best top-face heights, metres
    fibers.png, heights.png, error.png, tb/ (TensorBoard scalars)
"""

from __future__ import annotations

import csv
import json
import os
import pickle
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.fibers import fiber_mask
from sim.metrics import simulation_error
from sim.targets import alignment_for, load_target, scoring

from .evaluate import Evaluator, genome_to_pattern
from .tb import ScalarWriter

# A comparison's note in a run folder of where its cell runs (optim.grid); it is not part of the run.
CELL_FILE = "cell.json"


# Under this error a trial's best sheet is the target's own shape (the design that made it): no sheet does
# better, so a run whose every trial is there stops instead of spending the rest of its generations.
EXACT = 1e-6


class RunError(ValueError):
    """A run folder or setting that cannot be used; the message says why and what to do."""


def package_version() -> str:
    try:
        return version("fibersheet")
    except PackageNotFoundError:
        return "unknown"


# What a sheet typically costs the simulator, for the estimate printed when a run starts. On the CPU one core
# spends about 4.5 s on a 50-voxel sheet (0.39-0.46 sheets/s on the 2-vCPU machine of bench/NOTES.md), and the
# cost grows about as n^3.4 (voxels times the steps to settle: 0.2-0.3 s a sheet on two cores at 25 voxels),
# plus a share per sheet for building and reading it. A GPU: the H100's GA study, 6,841 sheets in 42 s.
CPU_CORE_S_50 = 4.5
CPU_EXPONENT = 3.4
CPU_OVERHEAD_S = 0.1
GPU_S_50 = 0.006


def planned_sheets(method, budget: int | None = None) -> int:
    """About how many sheets a run simulates: every trial's first generation and its later ones (repeats that
    the memo saves are not foreseen), stopped by ``budget`` (over all trials, as ``evolve`` takes it)."""
    c = method.config
    per_trial = c.population + (c.generations - 1) * method.new_per_generation
    total = c.trials * per_trial
    return total if budget is None else min(total, budget)


def gpu_seconds(sheets: int, diameter: int, gpus: int = 1) -> float:
    # A small sheet does not fill a GPU: below a quarter of the 50-voxel cost the launches dominate.
    return sheets * GPU_S_50 * max((diameter / 50) ** CPU_EXPONENT, 0.25) / gpus


def cpu_seconds(sheets: int, diameter: int, cores: int) -> float:
    return sheets * (CPU_CORE_S_50 * (diameter / 50) ** CPU_EXPONENT + CPU_OVERHEAD_S) / cores


def human_duration(seconds: float) -> str:
    if seconds < 90:
        return "about a minute" if seconds > 40 else "under a minute"
    if seconds < 90 * 60:
        return f"about {seconds / 60:.0f} minutes"
    return f"about {seconds / 3600:.1f} hours"


def run_estimate(method, spec: SheetSpec, device: str, budget: int | None = None, cores: int | None = None) -> str:
    """One line for the start of a run: how many sheets, and typically how long they take on ``device``."""
    from sim.devices import resolve_devices, usable_cores

    sheets, n = planned_sheets(method, budget), spec.diameter_voxels
    devices = resolve_devices(device)
    if devices[0].startswith("cuda"):
        return (f"about {sheets:,} {n}-voxel sheets to simulate: typically "
                f"{human_duration(gpu_seconds(sheets, n, len(devices)))} on {len(devices)} GPU(s)")
    cores = cores or usable_cores()
    seconds = cpu_seconds(sheets, n, cores)
    line = f"about {sheets:,} {n}-voxel sheets to simulate: typically {human_duration(seconds)} on the CPU " \
           f"({cores} cores)"
    if seconds > 1800:
        line += (f". A CUDA GPU takes {human_duration(gpu_seconds(sheets, n))} (--device cuda); --quick takes "
                 f"{human_duration(cpu_seconds(240, 25, cores))} here")
    return line


def save_checkpoint(path: Path, state):
    """Pickle the whole optimizer state (populations, errors, RNGs, memo) atomically: a kill leaves the
    previous checkpoint or the new one, never half of one."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_bytes(pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(tmp, path)


def read_pickle(path: Path):
    """What ``save_checkpoint`` wrote to ``path``; a file that cannot be read back is a RunError naming it."""
    try:
        return pickle.loads(Path(path).read_bytes())
    except OSError:
        raise
    except Exception as exc:  # a truncated or foreign file fails in many ways, none of them the user's code
        raise RunError(f"{path} is damaged ({type(exc).__name__}: {exc}); the run cannot go on from it: start "
                       "again in a new --out, without --resume") from None


def load_checkpoint(path: Path):
    state = read_pickle(path)
    if not (hasattr(state, "generation") and hasattr(state, "evaluations")):
        raise RunError(f"{path} is not a checkpoint of an optimizer run ({type(state).__name__}); start again "
                       "in a new --out, without --resume")
    # Checkpoints of 0.1 kept each sheet's (error, top) in the memo; only the error is kept now.
    for memo in getattr(state, "memo", []):
        for key, value in memo.items():
            if isinstance(value, tuple):
                memo[key] = value[0]
    return state


def read_config(run: Path) -> dict:
    """A run folder's config.json, with an older folder's "ga" key read as "search"."""
    path = Path(run) / "config.json"
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunError(f"{run}: no config.json, so not a run folder of fibersheet") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunError(f"{path} is damaged ({exc})") from None
    if not isinstance(config, dict):
        raise RunError(f"{path} holds {type(config).__name__}, not a run's settings")
    if "search" not in config and "ga" in config:
        config["search"] = config.pop("ga")
    # Before "scoring" was written, every target was scored by the literal Eq. 1; before "first_trial", every
    # run began with trial 0.
    config.setdefault("scoring", scoring(None))
    if isinstance(config.get("search"), dict):
        config["search"].setdefault("first_trial", 0)
    return config


def write_json(path: Path, obj):
    """obj as JSON, replaced atomically (a kill leaves the old file or the new one)."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def check_budget(method, budget: int | None):
    """Raise RunError unless ``budget`` (sheets over all trials, or None) covers every trial's first
    generation, which runs whatever the budget."""
    c = method.config
    first = c.trials * c.population
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, np.integer))
                               or budget < first):
        raise RunError(f"budget must be a whole number of sheets, at least the first generation: {c.population} a "
                       f"trial (the population), {first} over {c.trials} trial(s); got {budget!r} in all")


def evolve(out: Path, target, method, spec: SheetSpec = SheetSpec(), relax: RelaxConfig = RelaxConfig(),
           device: str = "cpu", resume: bool = False, progress: bool = True, budget: int | None = None,
           label: str | None = None, starts=None) -> dict:
    """Run (or resume) an optimizer (GA, CMAES, AFPO: anything with start/step/best); returns best.json's summary.

    budget: stop before a generation would take the simulated sheets past this many.
    label: what the progress bar says is running (default: the method's name).
    starts: designs for the first generation and the restarts made from the target (``optim.inverse.MaskStarts``:
    its ``designs`` of the target's heights gives (j, 2, k, 4) and (r, j, 2, k, 4); its ``to_dict`` is kept in
    config.json), for a method with ``set_initial`` (the memetic search).
    """
    ga = method.config
    from tqdm import tqdm

    check_budget(method, budget)
    out = Path(out)
    checkpoint = out / "checkpoint.pkl"
    # The optimizer's settings are under "search" (runs before 0.2 called them "ga", whatever the method).
    align = alignment_for(target)
    settings = {"method": method.name, "target": str(target), "sheet": spec.to_dict(), "search": ga.to_dict(),
                "relax": relax.to_dict(), "budget": budget, "scoring": scoring(align), "device": device,
                "version": package_version()}
    if starts is not None:
        settings["starts"] = starts.to_dict()
    if resume:
        if not checkpoint.exists():
            raise RunError(f"{out}: nothing to resume (no checkpoint.pkl); start without --resume")
        saved = read_config(out)
        diff = [k for k in ("method", "target", "sheet", "search", "relax", "budget", "scoring", "starts")
                if saved.get(k) != settings.get(k)]
        if diff:
            hint = ("; this version scores a user's target with the offset and tilt between sheet and target "
                    "removed, so a run begun before it cannot go on: start a new one") if "scoring" in diff else ""
            if "starts" in diff:
                hint += ("; the run began from another mask net, other decodes, other swaps of "
                         "them (--decode-swaps; runs before the swaps' default did not record them) or another "
                         "version of the net's file (its sha256; a training that goes on rewrites it)")
            raise RunError(f"{out}: --resume with different settings ({', '.join(diff)}) than the run was started "
                           f"with{hint}")
    elif out.exists() and any(p.name != CELL_FILE for p in out.iterdir()):
        if not (out / "config.json").exists():
            raise RunError(f"{out} holds other files, not a run; choose a new or empty --out")
        raise RunError(f"{out} already holds a run; pass --resume to continue it or choose another --out")

    target_map = load_target(target, spec, relax, device)  # validated before anything is written
    evaluator = Evaluator(target_map, spec, relax, device, align=align)
    if starts is not None:
        method.set_initial(*starts.designs(target_map))
    out.mkdir(parents=True, exist_ok=True)
    if not resume:
        write_json(out / "config.json", settings)
    write_json(out / "status.json", {"state": "running", "note": "interrupted runs continue with --resume"})
    writer = ScalarWriter(out / "tb")

    def log(state):
        for t in range(ga.trials):
            row = state.history[-ga.trials + t]
            writer.add_scalar(f"trial{t}/best_error", row["best_error"], state.generation)
            writer.add_scalar(f"trial{t}/mean_error", row["mean_error"], state.generation)
        writer.add_scalar("all/best_error", min(b["error"] for b in method.best(state)), state.generation)
        writer.add_scalar("all/evaluations", state.evaluations, state.generation)

    # Wall time per generation and the simulator's share of it; not part of the checkpoint, since a resumed
    # run must end identical to an unstopped one and wall times never are.
    timing_path = out / "timing.json"
    timing = json.loads(timing_path.read_text()) if resume and timing_path.exists() else []

    def clock(generation: int, started: float):
        row = {"generation": generation, "wall_s": time.perf_counter() - started, **evaluator.take_timing()}
        timing.append(row)
        writer.add_scalar("time/generation_s", row["wall_s"], generation)
        writer.add_scalar("time/simulator_s", row["sim_s"], generation)
        write_json(timing_path, timing)

    try:
        started = time.perf_counter()
        if resume:
            state = load_checkpoint(checkpoint)
            evaluator.evaluations = state.evaluations
        else:
            state = method.start(evaluator)
            save_checkpoint(checkpoint, state)
            log(state)
            clock(state.generation, started)

        def best_error():
            return min(b["error"] for b in method.best(state))

        def exact():
            return max(b["error"] for b in method.best(state)) < EXACT

        def more():
            if state.generation + 1 >= ga.generations or exact():
                return False
            return budget is None or state.evaluations + ga.trials * method.new_per_generation <= budget

        with tqdm(total=ga.generations, initial=state.generation + 1, desc=f"{label or method.name} generations",
                  unit="gen", disable=not progress) as bar:
            bar.set_postfix(best=f"{best_error():.2%}")
            while more():
                started = time.perf_counter()
                state = method.step(state, evaluator)
                save_checkpoint(checkpoint, state)
                log(state)
                clock(state.generation, started)
                bar.update(1)
                bar.set_postfix(best=f"{best_error():.2%}")
            if exact() and bar.n < bar.total:  # a run that found the target's own shape ends the bar full
                bar.total = bar.n
                bar.set_postfix(best=f"{best_error():.2%}", stopped="exact")
                bar.refresh()
    finally:
        if hasattr(method, "close"):  # worker processes, if the method started any
            method.close()
    writer.close()
    if not np.isfinite(best_error()):
        write_json(out / "status.json", {"state": "failed", "note": "every simulated sheet diverged"})
        raise RunError(f"every one of the {state.evaluations} sheets simulated diverged, so the run found no "
                       "design: the sheet's settings (--spec) do not let this sheet settle")
    summary = write_results(out, state, target_map, spec, ga, method, align)
    done = {"state": "complete", "generations": state.generation + 1}
    if exact() and state.generation + 1 < ga.generations:
        done["stopped"] = summary["stopped"] = "exact"  # every trial found the target's own shape
    write_json(out / "status.json", done)
    return summary


def write_results(out: Path, state, target_map, spec: SheetSpec, ga, method, align=None) -> dict:
    write_json(out / "history.json", state.history)
    with open(out / "history.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(state.history[0]))
        w.writeheader()
        w.writerows(state.history)
    best = method.best(state)
    patterns = [genome_to_pattern(b["genome"]) for b in best]
    designs = []
    for t, (b, pattern) in enumerate(zip(best, patterns)):
        effective = {face: sum(1 for f in getattr(pattern, face) if fiber_mask(f, spec.diameter_voxels).any())
                     for face in ("top", "bottom")}
        design = {"trial": t, "error": b["error"], **pattern.to_dict(), "fibers_on_disc": effective}
        if align is not None and np.isfinite(b["error"]):  # a user's target: the literal Eq. 1 beside it
            design["error_eq1"] = float(simulation_error(b["top"], target_map))
        designs.append(design)
    overall = int(np.argmin([d["error"] for d in designs]))
    summary = {"method": method.name, "best_trial": overall, "best_error": designs[overall]["error"],
               "evaluations": state.evaluations, "generations": state.generation + 1, "designs": designs,
               "align": align, "sheet": spec.to_dict()}
    front = getattr(method, "front", lambda s: None)(state)
    if front is not None:
        summary["pareto_fronts"] = front
    write_json(out / "best.json", summary)
    tops = np.stack([b["top"] for b in best])
    np.savez_compressed(out / "best_heights.npz", target=target_map, heights=tops,
                        errors=np.array([d["error"] for d in designs]))
    from . import plots  # matplotlib takes about a second to import, which a refused command need not pay

    titles = [f"trial {t} ({d['error']:.2%})" for t, d in enumerate(designs)]
    n = spec.diameter_voxels
    plots.fiber_layouts(out / "fibers.png", patterns, n, titles)
    plots.height_comparison(out / "heights.png", target_map, tops, patterns, titles, align)
    gens = sorted({row["generation"] for row in state.history})
    best = np.array([[row["best_error"] for row in state.history if row["trial"] == t] for t in range(ga.trials)])
    plots.error_curve(out / "error.png", gens, best)
    return summary

