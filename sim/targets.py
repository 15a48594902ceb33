"""Target shapes: top-face height maps (n, n) in metres, NaN outside the disc."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .fibers import hand_saddle
from .grid import disc_mask
from .spec import RelaxConfig, SheetSpec

NAMES = ("saddle", "monkey_saddle")


def alignment_for(target) -> str | None:
    """How ``simulation_error`` scores a sheet against ``target``: None (the paper's literal Eq. 1) for the
    paper's named targets, which live in the simulator's own frame; "plane" for a user's target (a .npy, an
    array, a function), whose zero and tilt are arbitrary and are removed before scoring."""
    return None if isinstance(target, str) and target in NAMES else "plane"


def scoring(align: str | None) -> dict:
    """What a run folder's config.json says about how its errors were computed."""
    if align is None:
        return {"align": None, "error": "the paper's Eq. 1 as written: sum |s - t| / sum |t|"}
    return {"align": align, "error": "Eq. 1 after removing the least-squares offset and tilt (a + b x + c y) "
                                     "between sheet and target, and the target's own from the denominator; "
                                     "best.json's error_eq1 is the literal Eq. 1"}


class TargetError(ValueError):
    """A target that cannot be used; the message says what is wrong with it."""


def unit_coords(n: int) -> tuple[np.ndarray, np.ndarray]:
    """x, y (n, n) in [-1, 1]: x = (i - c)/c, y = (j - c)/c with c = (n - 1)/2."""
    c = (n - 1) / 2.0
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return (i - c) / c, (j - c) / c


@lru_cache(maxsize=8)
def _saddle(spec: SheetSpec, config: RelaxConfig, device: str) -> np.ndarray:
    from .simulate import simulate

    result = simulate(hand_saddle(spec.diameter_voxels), spec=spec, config=config, device=device, check=True)
    out = result.top[0]
    out.setflags(write=False)
    return out


def saddle(spec: SheetSpec = SheetSpec(), config: RelaxConfig = RelaxConfig(), device: str = "cpu") -> np.ndarray:
    """The simulated top-face shape of ``hand_saddle``, as in the paper (computed once per process)."""
    return _saddle(spec, config, device).copy()


def from_function(f, spec: SheetSpec = SheetSpec(), normalize_to=None) -> np.ndarray:
    """Evaluate f(x, y) on the disc, x and y scaled to [-1, 1].

    normalize_to: None to take f's values as metres, or a (min, max) pair to rescale f linearly onto.
    """
    n = spec.diameter_voxels
    x, y = unit_coords(n)
    mask = disc_mask(n)
    try:
        values = np.asarray(f(x, y), dtype=np.float64)
    except Exception as exc:  # a user's function: say which call failed
        raise TargetError(f"target function failed on the grid: {exc}") from exc
    if values.shape != (n, n):
        raise TargetError(f"target function returned shape {values.shape}, expected ({n}, {n})")
    values = np.where(mask, values, np.nan)
    if normalize_to is not None:
        lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
        if not hi > lo:
            raise TargetError("target function is constant on the disc; it cannot be normalized")
        a, b = normalize_to
        values = a + (values - lo) * (b - a) / (hi - lo)
    return validate(values, spec)


def monkey_saddle(spec: SheetSpec = SheetSpec(), config: RelaxConfig = RelaxConfig(), device: str = "cpu"):
    """f(x, y) = x^3 - 3 x y^2 on the disc, normalized to the [min, max] of the saddle's heights (paper §III.B)."""
    ref = saddle(spec, config, device)
    return from_function(lambda x, y: x**3 - 3 * x * y**2, spec, (np.nanmin(ref), np.nanmax(ref)))


def validate(values, spec: SheetSpec = SheetSpec(), name: str = "target") -> np.ndarray:
    """Check shape and finiteness inside the disc; return float64 (n, n) with NaN outside the disc."""
    n = spec.diameter_voxels
    if np.iscomplexobj(values):
        raise TargetError(f"{name}: complex numbers; heights are real numbers in metres")
    try:
        values = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TargetError(f"{name}: not an array of heights in metres ({exc})") from None
    if values.shape != (n, n):
        raise TargetError(f"{name}: height map has shape {values.shape}, expected ({n}, {n})")
    mask = disc_mask(n)
    bad = ~np.isfinite(values) & mask
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise TargetError(f"{name}: {bad.sum()} non-finite height(s) inside the disc, first at (i={i}, j={j})")
    if np.abs(values[mask]).max() > 10 * spec.diameter_voxels * spec.voxel_size_m:
        raise TargetError(f"{name}: heights up to {np.abs(values[mask]).max():.3g} m; heights are metres")
    return np.where(mask, values, np.nan)


def load_target(target, spec: SheetSpec = SheetSpec(), config: RelaxConfig = RelaxConfig(), device: str = "cpu"):
    """A target by name ('saddle', 'monkey_saddle'), by .npy path, by array, or by callable f(x, y) (metres)."""
    if isinstance(target, str) and not target.endswith(".npy"):
        if target == "saddle":
            return saddle(spec, config, device)
        if target == "monkey_saddle":
            return monkey_saddle(spec, config, device)
        raise TargetError(f"unknown target {target!r}; use one of {list(NAMES)} or a path to an (n, n) .npy file")
    if isinstance(target, (str, Path)):
        path = Path(target)
        try:
            values = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise TargetError(f"{path}: no such file") from None
        except (ValueError, OSError, EOFError) as exc:  # EOFError: an empty or truncated file
            raise TargetError(f"{path}: not a readable .npy array ({exc})") from None
        return validate(values, spec, name=str(path))
    if callable(target):
        return from_function(target, spec)
    return validate(target, spec)
