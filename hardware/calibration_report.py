"""The end of a calibration: uncertainty, what is identifiable, the calibrated sheet, its errors and files."""

from __future__ import annotations

import csv
import re

import numpy as np

from . import calibration_plots, identify
from .sheet_params import STRETCH_FIELDS

# A null direction's entry below this (of a unit vector) does not involve that parameter.
INVOLVED = 0.05
# The calibrated sheet, moved along the null directions to hold the pivots at their start (and with the
# undetermined values reset), may cost this much more than the best point before the best point is kept.
MOVED_TOLERANCE = 0.01


def _term(param) -> str:
    """What a log coordinate is the log of."""
    return f"(1 + {param.name})" if param.name in STRETCH_FIELDS else param.name


def _expression(params, c: np.ndarray) -> str:
    def power(p, e):
        e = abs(e)
        return _term(p) if np.isclose(e, 1.0) else f"{_term(p)}^{e:g}"

    up = [power(p, e) for p, e in zip(params, c) if e > 0]
    down = [power(p, e) for p, e in zip(params, c) if e < 0]
    text = " * ".join(up) or "1"
    if down:
        text += " / " + (down[0] if len(down) == 1 else "(" + " * ".join(down) + ")")
    return text


def _clean(null: np.ndarray) -> np.ndarray:
    """Null directions with the entries that are finite-difference noise set to zero."""
    if null.shape[1] == 0:
        return null
    null = np.where(np.abs(null) < INVOLVED, 0.0, null)
    return null / np.linalg.norm(null, axis=0)


def _spread(samples: np.ndarray) -> np.ndarray:
    return samples.std(axis=0, ddof=1) if len(samples) > 1 else np.zeros(samples.shape[1:])


def analyse(problem, state, config) -> dict:
    """Uncertainties (log units), the classification of each parameter and the calibrated point x (k,)."""
    k = len(problem.params)
    null = _clean(state.null)
    basis = identify.complement(null, k)
    if basis.shape[1]:
        rng = np.random.default_rng([config.seed, 1])
        steps = identify.bootstrap(problem.real, state.best_sim, state.jac, problem.xy,
                                   problem.denominators(state.best_sim), basis, problem.lo - state.best_x,
                                   problem.hi - state.best_x, config.bootstrap, rng)
    else:
        steps = np.zeros((2, k))
    samples = state.best_x + steps
    cov = identify.curvature_covariance(problem.real, state.best_sim, state.jac, problem.xy, basis)
    # Two estimates, the larger reported: the bootstrap misses a direction the linearized fit finds nearly
    # flat (its L1 solution then sits on the same bound in every draw), the curvature does not.
    sigma = np.maximum(_spread(samples), np.sqrt(np.clip(np.diag(cov), 0, None)))
    involved = np.linalg.norm(null, axis=1) > 0 if null.shape[1] else np.zeros(k, bool)
    undetermined = ~involved & (4 * sigma > problem.hi - problem.lo)
    pivots, combos = identify.determined_combinations(null)
    x = state.best_x.copy()
    if pivots:  # slide along the null directions until the pivots are back at their start: nothing changes
        alpha = np.linalg.solve(null[pivots], x[pivots] - problem.x0[pivots])
        x = x - null @ alpha
    x[undetermined] = problem.x0[undetermined]
    return {"null": null, "sigma": sigma, "samples": samples, "cov": cov, "involved": involved,
            "undetermined": undetermined,
            "pivots": pivots, "combos": combos, "x": x}


def _parameters(problem, found) -> tuple[dict, list, list]:
    fitted, unseen, combos = {}, [], []
    x, sigma = found["x"], found["sigma"]
    for j, p in enumerate(problem.params):
        entry = {"start": p.start, "bounds": [p.low, p.high]}
        if found["involved"][j] or found["undetermined"][j]:
            if found["undetermined"][j]:
                reason = (f"the captures do not determine it within its bounds: its 2-sigma range "
                          f"(x{np.exp(2 * sigma[j]):.3g} either way) is wider than the bounds")
            elif j in found["pivots"] and not any(c[j] for c in found["combos"].values()):
                reason = "it has no effect on the marker heights"
            else:
                reason = "the markers see only combinations of it with other parameters (determined_combinations)"
            entry.update(identifiable=False, value=None, uncertainty=None, reason=reason,
                         in_spec=float(p.from_log(x[j])))
            unseen.append({"parameter": p.name, "reason": reason})
        else:
            value = float(p.from_log(x[j]))
            slope = value + 1.0 if p.name in STRETCH_FIELDS else value  # d value / d x
            entry.update(identifiable=True, value=value, uncertainty=float(abs(slope) * sigma[j]),
                         relative_uncertainty=float(abs(slope) * sigma[j] / abs(value)) if value else None,
                         interval_1sigma=[float(p.from_log(x[j] - sigma[j])), float(p.from_log(x[j] + sigma[j]))])
        fitted[p.name] = entry
    for j, c in found["combos"].items():
        log_value = float(c @ x)
        spread = max(float(_spread(found["samples"] @ c)), float(np.sqrt(max(c @ found["cov"] @ c, 0.0))))
        combos.append({"combination": _expression(problem.params, c),
                       "exponents": {p.name: float(e) for p, e in zip(problem.params, c) if e},
                       "value": float(np.exp(log_value)), "uncertainty": float(np.exp(log_value) * spread),
                       "relative_uncertainty": spread,
                       "interval_1sigma": [float(np.exp(log_value - spread)), float(np.exp(log_value + spread))]})
    return fitted, unseen, combos


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def write_outputs(folder, problem, state, config) -> dict:
    """Simulate the calibrated sheet on every capture and write spec.json, calibration.json and the plots."""
    found = analyse(problem, state, config)
    if np.array_equal(found["x"], state.best_x):  # the fitted captures' heights there are known
        after = np.concatenate([state.best_sim, problem.simulate([found["x"]], "held-out", state)[0]])
    else:
        after = problem.simulate([found["x"]], "all", state)[0]
        cost = float(problem.costs(after[None, :len(problem.captures)])[0])
        if not cost <= state.best_cost * (1 + MOVED_TOLERANCE):
            # Sliding along the null directions or resetting the undetermined values was not free after all:
            # keep the best point, as it was found.
            found.update(x=state.best_x.copy(), moved={"cost": cost, "kept": state.best_cost})
            after = np.concatenate([state.best_sim, problem.simulate([found["x"]], "held-out", state)[0]])
    final = problem.spec(found["x"])
    errors = {name: identify.transfer_errors(sim, problem.real_all, problem.xy)
              for name, sim in (("before", state.before_sim), ("after", after))}
    fitted, unseen, combos = _parameters(problem, found)
    caps = []
    everything = problem.captures + problem.holdout
    for c, cap in enumerate(everything):
        role = "fitted" if c < len(problem.captures) else "held-out"
        e = {k: (float(v[c]) if np.isfinite(v[c]) else None) for k, v in errors.items()}
        caps.append({"folder": str(cap.folder), "role": role, "transfer_error_before": e["before"],
                     "transfer_error_after": e["after"],
                     "markers": [{"marker": j, "measured_m": float(cap.heights_m[j]),
                                  "simulated_before_m": _finite(state.before_sim[c, j]),
                                  "simulated_after_m": _finite(after[c, j])} for j in range(len(cap.heights_m))]})
    fit_caps = [c for c in caps if c["role"] == "fitted"]
    held = [c for c in caps if c["role"] == "held-out"]
    summary = {
        "fitted": fitted, "not_identifiable": unseen, "determined_combinations": combos,
        "transfer_error": {
            "fitted": {"before": _mean(c["transfer_error_before"] for c in fit_caps),
                       "after": _mean(c["transfer_error_after"] for c in fit_caps)},
            "held_out": None if not held else {"before": _mean(c["transfer_error_before"] for c in held),
                                               "after": _mean(c["transfer_error_after"] for c in held)}},
        "captures": caps, "sheets_simulated": state.sheets, "generations": state.generation,
        "cost": "the mean over the fitted captures of Eq. 2 (sum |s_j - r_j| / sum |r_j|) with each capture's "
                "resting offset and tilt (the least-squares plane of r - s) removed, as fibersheet capture does",
        "uncertainty": f"1 sigma: the larger of the spread of the linearized L1 fit over {config.bootstrap} draws "
                       "of each capture's markers with replacement (a bootstrap over markers) and the curvature "
                       "estimate (pi/2) s^2 (J'J)^-1 (s: the residuals' RMS)",
        "start_sheet": problem.start.to_dict(), "sheet": final.to_dict(), "cost_best_seen": state.best_cost,
        "null_checks": state.null_checks, "polish": state.polish,
    }
    if "moved" in found:
        summary["note"] = (f"holding the pivots (and the undetermined values) at their start would have raised the "
                           f"cost from {found['moved']['kept']:.2%} to {found['moved']['cost']:.2%}, so spec.json "
                           "holds the best point found instead")
    folder.write("spec.json", final.to_dict())
    folder.write("calibration.json", summary)
    folder.write("history.json", state.history)
    with open(folder.path / "history.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(state.history[0]))
        writer.writeheader()
        writer.writerows(state.history)
    for c, (cap, entry) in enumerate(zip(everything, caps)):
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", cap.name) or "capture"
        calibration_plots.capture_heights(folder.path / f"heights_{c}_{name}.png", f"{cap.name} ({entry['role']})",
                                          cap.heights_m, state.before_sim[c], after[c], problem.xy,
                                          entry["transfer_error_before"], entry["transfer_error_after"])
    calibration_plots.errors(folder.path / "errors.png", caps)
    start_cost = float(problem.costs(state.before_sim[None, :len(problem.captures)])[0])
    calibration_plots.search(folder.path / "search.png", state.history, state.polish, start_cost)
    return summary


def _finite(v):
    return float(v) if np.isfinite(v) else None
