"""The sheet numbers calibrate fits: which SheetSpec fields, their log coordinates and their bounds.

Every numeric SheetSpec field but the grid's ``diameter_voxels`` can be fitted. Each is searched in log
coordinates, where a factor is a step of the same size at any value: ln(value) for the moduli, the density
and the voxel size, and ln(1 + active_growth) for the growth (the middle layer's stretch, positive for any
growth a SheetSpec allows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from sim import SheetSpec

# Fields searched as ln(1 + value): a fraction that may be zero or negative.
STRETCH_FIELDS = ("active_growth",)
# A SheetSpec's own limits on the growth (SheetSpec.__post_init__).
GROWTH_RANGE = (-0.5, 2.0)
# Default bounds: a factor of 10 either way for the moduli and the density, 1.5 for the voxel size (the sheet
# can be measured with a ruler), half to twice the growth.
DEFAULT_FACTOR = {"voxel_size_m": 1.5}
MODULUS_FACTOR = 10.0
GROWTH_FACTOR = 2.0


def fittable() -> tuple[str, ...]:
    return tuple(f.name for f in fields(SheetSpec) if isinstance(f.default, float))


@dataclass(frozen=True)
class Parameter:
    """One fitted field: its starting value and bounds in its own units (see SheetSpec)."""

    name: str
    start: float
    low: float
    high: float

    def to_log(self, value):
        value = np.asarray(value, float)
        return np.log1p(value) if self.name in STRETCH_FIELDS else np.log(value)

    def from_log(self, x):
        x = np.asarray(x, float)
        return np.expm1(x) if self.name in STRETCH_FIELDS else np.exp(x)

    @property
    def log_bounds(self) -> tuple[float, float]:
        return float(self.to_log(self.low)), float(self.to_log(self.high))


def parse_fit(text: str) -> list[str]:
    """'active_growth,fiber_modulus_pa' -> the names, each checked."""
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if not names:
        raise ValueError("--fit names no parameter; give SheetSpec fields such as active_growth,fiber_modulus_pa")
    allowed = fittable()
    for name in names:
        if name == "diameter_voxels":
            raise ValueError("diameter_voxels cannot be fitted: it is the grid the designs are drawn on, not a "
                             "number of the material")
        if name not in allowed:
            raise ValueError(f"--fit: unknown sheet parameter {name!r}; the ones that can be fitted are "
                             f"{', '.join(allowed)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--fit names {', '.join(dup)} twice")
    return names


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    """'active_growth=0.1:0.5,fiber_modulus_pa=1e6:2e7' -> {name: (low, high)}."""
    out = {}
    for item in [i.strip() for i in (text or "").split(",") if i.strip()]:
        name, sep, rng = item.partition("=")
        low, colon, high = rng.partition(":")
        try:
            if not (sep and colon):
                raise ValueError
            out[name.strip()] = (float(low), float(high))
        except ValueError:
            raise ValueError(f"--bounds {item!r}: write NAME=LOW:HIGH, e.g. active_growth=0.15:0.6") from None
    return out


def default_bounds(name: str, start: float) -> tuple[float, float]:
    if name in STRETCH_FIELDS:
        if start <= 0:
            raise ValueError(f"{name} starts at {start}: give its bounds, e.g. --bounds {name}=0.1:0.5")
        return start / GROWTH_FACTOR, min(start * GROWTH_FACTOR, GROWTH_RANGE[1] - 0.05)
    factor = DEFAULT_FACTOR.get(name, MODULUS_FACTOR)
    return start / factor, start * factor


def make_parameters(names, spec: SheetSpec, bounds: dict | None = None, where: str = "the starting sheet") -> list:
    """The fitted parameters, started at ``spec``'s values, within ``bounds`` (or the defaults).

    where: how messages call the starting sheet (the captures' sheet, or --spec FILE).
    """
    bounds = dict(bounds or {})
    extra = sorted(set(bounds) - set(names))
    if extra:
        raise ValueError(f"--bounds given for {', '.join(extra)}, which --fit does not name")
    params = []
    for name in names:
        start = float(getattr(spec, name))
        low, high = bounds.get(name) or default_bounds(name, start)
        shown = f"{name}={low:g}:{high:g}"
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"bounds {shown}: need finite LOW < HIGH")
        if name in STRETCH_FIELDS and not (GROWTH_RANGE[0] < low and high < GROWTH_RANGE[1]):
            raise ValueError(f"bounds {shown}: a sheet's growth lies in ({GROWTH_RANGE[0]:g}, {GROWTH_RANGE[1]:g})")
        if name not in STRETCH_FIELDS and low <= 0:
            raise ValueError(f"bounds {shown}: {name} is positive, so LOW must be above 0")
        if not low <= start <= high:
            raise ValueError(f"bounds {shown} exclude the starting value {start:g} ({where}); widen them, or start "
                             "from a sheet inside them with --spec")
        params.append(Parameter(name, start, float(low), float(high)))
    return params


def spec_at(spec: SheetSpec, params, x) -> SheetSpec:
    """``spec`` with the fitted fields set from log coordinates x (k,)."""
    values = {p.name: float(p.from_log(xi)) for p, xi in zip(params, x)}
    if "active_growth" in values:  # a finite-difference step past the growth's limits stays just inside
        values["active_growth"] = float(np.clip(values["active_growth"], GROWTH_RANGE[0] + 1e-6,
                                                GROWTH_RANGE[1] - 1e-6))
    return replace(spec, **values)
