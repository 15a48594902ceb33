"""``fibersheet compare``: every method on every target with the same budget of simulated sheets.

Each method runs once per target with ``seeds`` independent trials side by side (trial t has its own
seed stream, so this equals ``seeds`` separate runs); the budget holds per trial. RL counts every sheet
it simulates, training included.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim import RelaxConfig, SheetSpec  # noqa: E402

from .methods import make_method  # noqa: E402

METHODS = ("memetic", "ga", "cmaes", "afpo", "ppo", "ngopt")
# Sheets per generation: the paper's 20 for its GA and the methods compared with it; the batched methods
# take larger generations, which cost a GPU about as much time as one sheet.
POPULATION = {"ga": 20, "cmaes": 20, "afpo": 20, "memetic": 48, "ngopt": 48}


def check_methods(methods) -> list[str]:
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    return list(methods)


def curves(history, trials):
    """Per trial: (evaluations, best error so far) arrays."""
    out = []
    for t in range(trials):
        rows = [r for r in history if r["trial"] == t]
        per_trial = [r.get("trial_evaluations", r["evaluations"] / trials) for r in rows]
        out.append((np.array(per_trial, float),
                    np.minimum.accumulate([r["best_error"] for r in rows])))
    return out


def run_one(method_name, target, folder, budget, seeds, population, k, spec, relax, device, progress):
    from .run import evolve

    t0 = time.perf_counter()
    if method_name == "ppo":
        from .rl import train

        summary = train(folder, target, budget=budget, seeds=seeds, fibers_per_face=k, spec=spec, relax=relax,
                        device=device, progress=progress, label=f"{folder.parent.name} ppo")
        history = json.loads((folder / "history.json").read_text())
    else:
        population = POPULATION[method_name] if population is None else population * POPULATION[method_name] // 20
        per_generation = population - 1 if method_name == "ga" else population
        generations = 1 + max(0, (budget - population) // per_generation)
        if budget < population:
            raise ValueError(f"budget {budget} is below one generation ({population} sheets) for {method_name}")
        method = make_method(method_name, fibers_per_face=k, population=population, generations=generations,
                             trials=seeds, seed=0)
        summary = evolve(folder, target, method, spec, relax, device, budget=budget * seeds, progress=progress,
                         label=f"{folder.parent.name} {method_name} ({seeds} seeds)")
        history = json.loads((folder / "history.json").read_text())
    wall = time.perf_counter() - t0
    errors = np.array([d["error"] for d in summary["designs"]])
    # A seed whose sheets all diverged has an infinite error: the mean says so, and the spread is undefined.
    std = float(errors.std()) if np.isfinite(errors).all() else float("nan")
    return {"method": method_name, "target": target, "seeds": seeds, "budget_per_seed": budget,
            "evaluations": int(summary["evaluations"]), "mean_error": float(errors.mean()),
            "best_error": float(errors.min()), "std_error": std, "errors": errors.tolist(),
            "wall_s": wall, "folder": str(folder)}, curves(history, seeds)


def compare(out: Path, targets, methods, budget: int, seeds: int, population: int | None = None, spec=SheetSpec(),
            relax=RelaxConfig(), device="cpu", progress=True) -> list[dict]:
    methods = check_methods(methods)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty; choose another --out")
    rows, all_curves = [], {}
    for target in targets:
        name = Path(target).stem if str(target).endswith(".npy") else target
        k = 7 if target == "monkey_saddle" else 5
        for m in methods:
            row, cur = run_one(m, target, out / name / m, budget, seeds, population, k, spec, relax, device, progress)
            rows.append(row)
            all_curves[(name, m)] = cur
        plot_target(out / f"{name}.png", name, {m: all_curves[(name, m)] for m in methods}, budget)
    (out / "compare.json").write_text(json.dumps(rows, indent=1))
    (out / "compare.md").write_text(markdown(rows, budget, seeds, spec))
    return rows


def plot_target(path, name, method_curves, budget):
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


def markdown(rows, budget, seeds, spec) -> str:
    lines = ["# Optimizer comparison", "",
             f"Budget {budget} simulated sheets per seed, {seeds} seed(s), {spec.diameter_voxels}-voxel sheet.", "",
             "| target | method | mean error | best | std | sheets (all seeds) | wall s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['target']} | {r['method']} | {r['mean_error']:.2%} | {r['best_error']:.2%} | "
                     f"{r['std_error']:.2%} | {r['evaluations']} | {r['wall_s']:.1f} |")
    return "\n".join(lines) + "\n"
