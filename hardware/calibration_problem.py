"""What every stage of a calibration shares: the captures, the fitted parameters, the starting sheet, and
the simulation of many candidate sheets on many captures in one batch."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim import RelaxConfig, SheetSpec, simulate
from sim.grid import marker_centres_m
from sim.metrics import marker_heights
from sim.spec import load_spec

from . import identify
from .sheet_params import spec_at

# The cost CMA-ES is told for a candidate that did not settle on every capture (a transfer error of 100,000 %).
PENALTY = 1e3


class CalibrationError(ValueError):
    """Captures, settings or a run folder that calibrate cannot use; the message says which and why."""


class Problem:
    """The captures, the parameters and the simulator settings: what every stage shares."""

    def __init__(self, captures, holdout, params, start: SheetSpec, relax: RelaxConfig, device: str):
        self.captures, self.holdout, self.params = list(captures), list(holdout), params
        self.start, self.relax, self.device = start, relax, device
        self.names = [p.name for p in params]
        self.x0 = np.array([float(p.to_log(p.start)) for p in params])
        self.lo = np.array([p.log_bounds[0] for p in params])
        self.hi = np.array([p.log_bounds[1] for p in params])
        self.xy = marker_centres_m(start.diameter_voxels, start.voxel_size_m)
        self.real = np.stack([c.heights_m for c in self.captures])
        self.real_all = np.stack([c.heights_m for c in self.captures + self.holdout])

    def spec(self, x) -> SheetSpec:
        return spec_at(self.start, self.params, x)

    def simulate(self, xs, which: str, state=None):
        """Marker heights (len(xs), captures, m) of every point on the "fitted", "held-out" or "all" captures,
        one batch; NaN where a sheet did not settle. A fitted voxel size is simulated at the starting one and
        its heights scaled: without gravity the equilibrium is scale-free (a test checks it against a
        direct simulation), and so every candidate stays on one grid, in one batch."""
        caps = {"fitted": self.captures, "held-out": self.holdout, "all": self.captures + self.holdout}[which]
        if not caps or not len(xs):
            return np.zeros((len(xs), len(caps), len(self.xy)))
        specs, scales = [], []
        for x in xs:
            spec = self.spec(x)
            scales.append(spec.voxel_size_m / self.start.voxel_size_m)
            specs += [replace(spec, voxel_size_m=self.start.voxel_size_m)] * len(caps)
        result = simulate([c.pattern for _ in xs for c in caps], spec=specs, config=self.relax, device=self.device)
        heights = marker_heights(result.top).reshape(len(xs), len(caps), -1)
        settled = (result.converged & ~result.diverged).reshape(len(xs), len(caps))
        heights = np.where(settled[..., None], heights * np.array(scales)[:, None, None], np.nan)
        if state is not None:
            state.sheets += len(specs)
        return heights

    def costs(self, sim: np.ndarray) -> np.ndarray:
        """(P,) the mean transfer error over the fitted captures of each point's heights (P, C, m)."""
        errors = identify.transfer_errors(sim, self.real, self.xy)
        return np.where(np.isfinite(errors).all(axis=-1), errors.mean(axis=-1), PENALTY)

    def denominators(self, sim: np.ndarray) -> np.ndarray:
        """(C,): each fitted capture's Eq. 2 denominator at ``sim`` (C, m): its summed leveled heights."""
        return np.abs(identify.level(self.real, sim, self.xy)).sum(axis=-1)

    def to_unit(self, x):
        return (np.asarray(x) - self.lo) / (self.hi - self.lo)

    def from_unit(self, u):
        return self.lo + np.asarray(u) * (self.hi - self.lo)


def common_sheet(captures) -> SheetSpec:
    """The sheet every capture's design was made for, or an error naming two that disagree."""
    first = captures[0]
    for other in captures[1:]:
        if other.sheet != first.sheet:
            differ = [k for k, v in first.sheet.to_dict().items() if other.sheet.to_dict()[k] != v]
            shown = ", ".join(f"{k} {getattr(first.sheet, k)} vs {getattr(other.sheet, k)}" for k in differ)
            raise CalibrationError(f"captures {first.folder} and {other.folder} were measured on different sheets "
                                   f"({shown}); give the sheet to start from with --spec")
    return first.sheet


def start_sheet(captures, spec) -> tuple[SheetSpec, str]:
    """The sheet to start from: the captures' common one, or ``spec`` (a SheetSpec, a dict or a JSON path)
    with the fields it leaves out taken from the captures'; and how messages call it."""
    recorded = common_sheet(captures) if spec is None else captures[0].sheet
    if spec is None:
        return recorded, f"the sheet of the captures' designs, {captures[0].folder / 'design.json'}"
    if isinstance(spec, SheetSpec):
        sheet, where = spec, "the given sheet"
    elif isinstance(spec, dict):
        sheet, where = SheetSpec.from_dict({**recorded.to_dict(), **spec}), "the given sheet"
    else:
        sheet, where = load_spec(spec, defaults=recorded.to_dict()), f"--spec {spec}"
    for c in captures:
        if c.sheet.diameter_voxels != sheet.diameter_voxels:
            raise CalibrationError(f"{where} is {sheet.diameter_voxels} voxels across, but capture {c.folder} "
                                   f"measured a design for {c.sheet.diameter_voxels}")
    return sheet, where
