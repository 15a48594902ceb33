"""``fibersheet calibrate``: the sheet's numbers fitted to captured sheets.

The cost of a candidate sheet is the paper's Eq. 2 between its simulated and the measured marker
heights, each capture's resting tilt removed as ``capture`` does, averaged over the fitted captures.
The search runs in three stages, each on the batched simulator:

1. CMA-ES (pycma) on the log-parameters, scaled to [0, 1] within their bounds: every candidate of a
   generation on every capture in one ``simulate`` batch. A candidate whose sheet does not settle on
   some capture is told a large finite cost.
2. The marker heights' Jacobian at the best candidate (one-sided differences, one batch), the directions
   it cannot see (singular values far below the largest, then confirmed by simulating a factor-2 step
   along them that changes no marker height: a modulus scale, the density), and a few chord steps: the
   linearized cost is an L1 fit, solved exactly as a linear program within a trust region, each step kept
   only if the simulated cost falls.
3. The uncertainty: the linearized fit repeated on markers drawn with replacement (a bootstrap over
   markers, each capture's plane refitted to its draw); and the held-out captures' errors.

A parameter the markers cannot see along is reported as not identifiable, with the combinations they do
determine (e.g. fiber_modulus_pa / passive_modulus_pa) instead, and keeps its starting value in spec.json.
One whose 2-sigma range is wider than its bounds is reported as not determined by these captures, and
keeps its starting value too. The folder's files are listed in ``calibrate``'s docstring.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cma
import numpy as np

from sim import RelaxConfig

from . import identify
from .calibration_problem import PENALTY, CalibrationError, Problem, start_sheet
from .calibration_report import write_outputs
from .captured import CaptureData, read_capture_dir
from .run_folder import RunFolder
from .sheet_params import make_parameters

# How far (in log units: a factor of 2) the check steps along a direction the Jacobian hardly sees, and how
# many times a suspect is corrected and stepped again.
NULL_STEP = math.log(2.0)
NULL_ROUNDS = 3
# The chord steps end when one gains less than this fraction of the cost.
POLISH_GAIN = 1e-3


@dataclass(frozen=True, kw_only=True)
class CalibrationConfig:
    """population: CMA-ES candidates a generation, each simulated on every fitted capture; generations:
    CMA-ES generations; sigma0: its first step, a fraction of each parameter's log-bounds; polish_steps:
    chord steps after the search; polish_trust: the largest first chord step, a fraction of the
    log-bounds; fd_step: the Jacobian's step, a fraction of the log-bounds; bootstrap: draws of the markers
    for the uncertainty; null_rtol: singular values below this fraction of the largest are checked for
    being null; null_change: a direction along which a step of ln 2 either way changes the leveled marker
    heights by less than this fraction of their relief is null (``_null_directions``)."""

    population: int = 12
    generations: int = 15
    sigma0: float = 0.2
    seed: int = 0
    polish_steps: int = 5
    polish_trust: float = 0.1
    fd_step: float = 0.02
    bootstrap: int = 200
    null_rtol: float = 0.01
    null_change: float = 1e-3

    def __post_init__(self):
        for name in ("population", "generations", "bootstrap"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < (2 if name != "generations" else 1):
                raise ValueError(f"{name} must be an integer of at least {2 if name != 'generations' else 1}, "
                                 f"got {value!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.polish_steps, int) or self.polish_steps < 0:
            raise ValueError(f"polish_steps must be an integer >= 0, got {self.polish_steps!r}")
        for name in ("sigma0", "polish_trust", "fd_step", "null_rtol", "null_change"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value < 1):
                raise ValueError(f"{name} must be in (0, 1), got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def planned_sheets(config: CalibrationConfig, k: int, fitted: int, held_out: int) -> int:
    """At most the sheets a run simulates, besides 2 per fitted capture for each check of a direction the
    markers may not see."""
    c = config
    return 2 * (fitted + held_out) + fitted * (c.population * c.generations + k + c.polish_steps)


class GeneratorNormal:
    """pycma's ``randn(lam, N)`` from a numpy Generator, so a checkpoint resumes the same draws."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


@dataclass
class CalibrationState:
    """All a resumed run needs. x: log coordinates (k,); sim: marker heights (C, m) or (C + H, m), metres."""

    stage: str  # "search" (CMA-ES), then "polish" (the Jacobian, the null directions and the chord steps)
    generation: int  # CMA-ES generations done
    strategy: object
    best_x: np.ndarray
    best_cost: float
    best_sim: np.ndarray
    before_sim: np.ndarray
    history: list
    sheets: int
    jac: np.ndarray | None = None
    null: np.ndarray | None = None  # (k, q): the confirmed null directions
    null_checks: list = field(default_factory=list)
    polish: list = field(default_factory=list)
    polish_done: bool = False
    trust: float | None = None  # the next chord step's largest move, a fraction of the log-bounds


def _start(problem: Problem, config: CalibrationConfig) -> CalibrationState:
    """The starting sheet on every capture, and CMA-ES's first generation; checks that each design settles."""
    before = problem.simulate([problem.x0], "all")[0]
    sheets = len(problem.captures) + len(problem.holdout)
    rng = np.random.default_rng(config.seed)
    opts = {"bounds": [0.0, 1.0], "popsize": config.population, "seed": np.nan, "randn": GeneratorNormal(rng),
            "verbose": -9, "verb_log": 0, "verb_disp": 0}
    if len(problem.params) == 1:
        # pycma 4.6 fails ("not yet initialized (dimension needed)") when it caps a 1-D search's step at the
        # bounds' width; the bounds still hold every candidate without the cap.
        opts["maxstd"] = np.inf
    es = cma.CMAEvolutionStrategy(problem.to_unit(problem.x0), config.sigma0, opts)
    C = len(problem.captures)
    state = CalibrationState("search", 0, es, problem.x0.copy(), float(problem.costs(before[None, :C])[0]),
                             before[:C].copy(), before, [], sheets)
    settled = np.isfinite(before[:C]).all(axis=-1)
    sim = _generation(problem, state)
    settled |= np.isfinite(sim).all(axis=-1).any(axis=0)
    for c in np.flatnonzero(~settled):
        tried = 1 + config.population
        raise CalibrationError(f"capture {problem.captures[c].folder}: its design did not settle on any of the "
                               f"{tried} sheets tried (the starting sheet and CMA-ES's first {config.population} "
                               "candidates): it diverges or needs more steps (--max-steps) everywhere in the "
                               "bounds; check the design and the bounds")
    return state


def _generation(problem: Problem, state: CalibrationState) -> np.ndarray:
    es = state.strategy
    us = [np.asarray(u) for u in es.ask()]
    xs = [problem.from_unit(u) for u in us]
    sim = problem.simulate(xs, "fitted", state)
    costs = problem.costs(sim)
    es.tell(us, list(costs))
    k = int(np.argmin(costs))
    if costs[k] < state.best_cost:
        state.best_x, state.best_cost, state.best_sim = xs[k], float(costs[k]), sim[k]
    finite = costs[costs < PENALTY]
    state.history.append({
        "generation": state.generation, "best_cost": state.best_cost, "generation_best": float(costs.min()),
        "generation_mean": float(finite.mean()) if len(finite) else None, "unsettled": int((costs >= PENALTY).sum()),
        "sigma": float(es.sigma), "sheets": state.sheets,
        **{p.name: float(p.from_log(v)) for p, v in zip(problem.params, state.best_x)}})
    state.generation += 1
    return sim


def _jacobian(problem: Problem, state: CalibrationState, config: CalibrationConfig):
    """One-sided differences from the best point (whose heights are known), stepping inward at a bound; then
    the null directions, each confirmed by a simulated step."""
    k = len(problem.params)
    h = config.fd_step * (problem.hi - problem.lo)
    h = np.where(state.best_x + h <= problem.hi, h, -h)
    sim = problem.simulate([state.best_x + h[j] * np.eye(k)[j] for j in range(k)], "fitted", state)
    jac = np.moveaxis((sim - state.best_sim) / h[:, None, None], 0, -1)  # (C, m, k)
    if not np.isfinite(jac).all():
        raise CalibrationError("a sheet beside the best candidate did not settle, so the fit's sensitivity is "
                               "unknown there; narrow the bounds away from where the sheets diverge")
    state.jac = jac
    state.null = _null_directions(problem, state, config, identify.leveled_relief(state.best_sim, problem.xy))


def _null_directions(problem: Problem, state: CalibrationState, config: CalibrationConfig, relief) -> np.ndarray:
    """(k, q): the directions the markers cannot see. Each suspect (a nearly blind direction of the Jacobian)
    is stepped a factor 2 each way; it is null if the leveled heights then change by less than null_change
    of their relief. If they change more, but only as the other directions' linear effects explain (the
    Jacobian's error mixes a little of them into it), the suspect is corrected by what the fit found,
    snapped to a simple power law if one is that close (``identify.snap``), and tried again, up to
    NULL_ROUNDS times; a change the others cannot explain is a real, if weak, effect."""
    k = len(problem.params)
    pending = dict(enumerate(identify.null_candidates(state.jac, relief, problem.xy, config.null_rtol).T))
    checks, null = {}, np.zeros((k, 0))
    for attempt in range(1, NULL_ROUNDS + 1):
        if not pending:
            break
        order = list(pending)
        sim = problem.simulate([state.best_x + s * NULL_STEP * pending[q] for q in order for s in (1, -1)],
                               "fitted", state)
        for i, q in enumerate(order):
            d = pending.pop(q)
            steps = [sim[2 * i] - state.best_sim, sim[2 * i + 1] - state.best_sim]
            entry = checks[q] = {"direction": dict(zip(problem.names, map(float, d))), "attempts": attempt,
                                 "null": False}
            if not np.isfinite(steps).all():
                entry["note"] = "a sheet a factor 2 along it did not settle: the markers do see it"
                continue
            other = identify.complement(d[:, None], k)
            entry["relative_change"], _ = identify.unexplained_change(steps, state.jac, np.zeros((k, 0)),
                                                                      problem.xy, relief)
            left, (up, down) = identify.unexplained_change(steps, state.jac, other, problem.xy, relief)
            entry["relative_change_unexplained"] = left
            if entry["relative_change"] < config.null_change:
                fresh = d - null @ (null.T @ d)  # two suspects may lead to one null direction
                if np.linalg.norm(fresh) < 0.3:
                    entry["note"] = "the same null direction as another"
                    continue
                entry["null"] = True
                null = np.column_stack([null, fresh / np.linalg.norm(fresh)])
            elif left < config.null_change and attempt < NULL_ROUNDS:
                corrected = d - other @ ((up - down) / (2 * NULL_STEP))
                pending[q] = identify.snap(corrected)
    state.null_checks = [checks[q] for q in sorted(checks)]
    return null


def _polish_step(problem: Problem, state: CalibrationState, config: CalibrationConfig):
    """One chord step: the linearized L1 fit from the best point (with the Jacobian of stage 2) within a trust
    region, kept if the simulated cost falls; after a step not kept the next may move half as far."""
    basis = identify.complement(state.null, len(problem.params))
    if basis.shape[1] == 0:
        state.polish_done = True
        return
    width = problem.hi - problem.lo
    if state.trust is None:
        state.trust = config.polish_trust
    trust = state.trust * width
    lower, upper = np.maximum(problem.lo - state.best_x, -trust), np.minimum(problem.hi - state.best_x, trust)
    dx = identify.linear_step(problem.real, state.best_sim, state.jac, problem.xy,
                              problem.denominators(state.best_sim), basis, lower, upper)
    if np.max(np.abs(dx) / width) < 1e-4:  # below what the relaxation resolves
        state.polish.append({"cost": state.best_cost, "accepted": False, "note": "no step left"})
        state.polish_done = True
        return
    x = state.best_x + dx
    sim = problem.simulate([x], "fitted", state)[0]
    cost = float(problem.costs(sim[None])[0])
    accepted = cost < state.best_cost
    state.polish.append({"cost": cost, "accepted": accepted,
                         **{p.name: float(p.from_log(v)) for p, v in zip(problem.params, x)}})
    if accepted:
        # A step that gains less than POLISH_GAIN of the cost has reached the noise: more would only wander.
        state.polish_done = state.best_cost - cost < POLISH_GAIN * state.best_cost
        state.best_x, state.best_cost, state.best_sim = x, cost, sim
    else:  # the linearization did not hold that far: half this step is the most the next may take
        state.trust = 0.5 * float(np.max(np.abs(dx) / width))


def calibrate(out, captures, holdout=(), fit=("active_growth",), bounds: dict | None = None, spec=None,
              config: CalibrationConfig = CalibrationConfig(), relax: RelaxConfig = RelaxConfig(), device: str = "cpu",
              resume: bool = False, progress=True) -> dict:
    """Fit the sheet parameters ``fit`` to the capture folders (or CaptureData) ``captures``; returns the
    contents of calibration.json.

    holdout: captures that are only scored, before and after. bounds: {name: (low, high)} in the field's
    units (default: ``sheet_params.default_bounds``). spec: the sheet to start from (a SheetSpec, dict or
    JSON path; fields it leaves out are the captures'); None: the sheet the captures' designs were made for.
    progress: True (a bar), False, or a callable(stage, state) called after each checkpoint.

    The run folder ``out``: config.json, status.json, checkpoint.pkl (after every generation and chord
    step; ``resume=True`` continues a killed run, ending as an uninterrupted one), history.json/.csv,
    spec.json (the calibrated SheetSpec), calibration.json, heights_<k>_<capture>.png (simulated against
    measured marker heights, before and after), errors.png and search.png.
    """
    captures = [c if isinstance(c, CaptureData) else read_capture_dir(c) for c in captures]
    holdout = [c if isinstance(c, CaptureData) else read_capture_dir(c) for c in holdout]
    if not captures:
        raise CalibrationError("give at least one capture folder to fit")
    start, where = start_sheet(captures + holdout, spec)
    params = make_parameters(list(fit), start, bounds, where)
    problem = Problem(captures, holdout, params, start, relax, device)
    folder = RunFolder(Path(out), _settings(problem, config))
    folder.check(resume)
    if resume:
        state = folder.load()
    else:
        state = _start(problem, config)  # every design checked before anything is written
        folder.begin(state)
    _report = _progress(progress, config)
    _report("search", state)
    while state.generation < config.generations:
        _generation(problem, state)
        folder.save(state)
        _report("search", state)
    if state.stage == "search":
        if state.best_cost >= PENALTY:
            raise CalibrationError("no sheet tried settled on every fitted capture at once (each design settles "
                                   "somewhere, but never all together): narrow the bounds or give more --generations")
        state.stage = "polish"
        _jacobian(problem, state, config)
        folder.save(state)
        _report("jacobian", state)
    while not state.polish_done and len(state.polish) < config.polish_steps:
        _polish_step(problem, state, config)
        folder.save(state)
        _report("polish", state)
    _report("close", state)
    summary = write_outputs(folder, problem, state, config)
    folder.finish()
    return summary


def _settings(problem: Problem, config: CalibrationConfig) -> dict:
    def describe(c):
        return {"folder": str(c.folder.resolve()), "design": c.pattern.to_dict(), "heights_m": c.heights_m.tolist()}

    return {"captures": [describe(c) for c in problem.captures], "holdout": [describe(c) for c in problem.holdout],
            "fit": {p.name: {"start": p.start, "bounds": [p.low, p.high]} for p in problem.params},
            "sheet": problem.start.to_dict(), "search": config.to_dict(), "relax": problem.relax.to_dict(),
            "device": problem.device}


def _progress(progress, config: CalibrationConfig):
    if callable(progress):
        return progress
    if not progress:
        return lambda stage, state: None
    from tqdm import tqdm

    bar = None

    def report(stage, state):
        nonlocal bar
        if stage == "search":
            if bar is None:
                bar = tqdm(total=config.generations, initial=state.generation, desc="calibrate: CMA-ES generations",
                           unit="gen")
            bar.update(state.generation - bar.n)
            bar.set_postfix(cost=f"{state.best_cost:.2%}", sheets=state.sheets)
        elif bar is not None:
            bar.close()
        if stage == "jacobian":
            tqdm.write(f"sensitivities at the best sheet: {len(state.null_checks)} direction(s) checked, "
                       f"{state.null.shape[1]} the markers cannot see")
        elif stage == "polish" and state.polish:
            step = state.polish[-1]
            tqdm.write(f"chord step {len(state.polish)}: cost {step['cost']:.2%}"
                       f"{'' if step['accepted'] else ' (not kept)'}")
    return report
