"""Fiber patterns: straight strain-limiting fibers on the top and bottom faces.

A fiber is a line between two integer grid points (x, y) = (i, j), rasterized with the all-octant integer
Bresenham algorithm (endpoints included) and clipped to the disc. JSON form::

    {"top": [[x0, y0, x1, y1], ...], "bottom": [[x0, y0, x1, y1], ...]}
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .grid import disc_mask

FACES = ("top", "bottom")
# Keys a design may carry beside its fibers (as in best.json); anything else is a typo worth reporting.
METADATA_KEYS = {"name", "error", "error_eq1", "trial", "fibers_on_disc", "train_wall_s", "sheet", "align",
                 "policy_error"}
Fiber = tuple[int, int, int, int]


class DesignError(ValueError):
    """A fiber pattern that cannot be simulated; the message names the offending fiber."""


class OffGridError(DesignError):
    """A fiber endpoint outside the sheet's grid: on another sheet the same design may fit."""


def bresenham(x0: int, y0: int, x1: int, y1: int) -> list[tuple[int, int]]:
    """Grid points of the line from (x0, y0) to (x1, y1), both included, in order; 8-connected."""
    points = []
    dx, dy = abs(x1 - x0), -abs(y1 - y0)
    sx, sy = (1 if x0 < x1 else -1), (1 if y0 < y1 else -1)
    err = dx + dy
    while True:
        points.append((x0, y0))
        if x0 == x1 and y0 == y1:
            return points
        e2 = 2 * err
        if e2 >= dy:
            err += dy
            x0 += sx
        if e2 <= dx:
            err += dx
            y0 += sy


def fiber_mask(fiber, n: int = 50) -> np.ndarray:
    """bool (n, n): the voxels of one fiber (x0, y0, x1, y1) that lie inside the disc."""
    return _fiber_mask(tuple(int(v) for v in fiber), n).copy()


@lru_cache(maxsize=65536)
def _fiber_mask(fiber: Fiber, n: int) -> np.ndarray:
    # An optimizer keeps re-drawing the fibers of its parents: rasterize each one once.
    out = np.zeros((n, n), dtype=bool)
    for x, y in bresenham(*fiber):
        out[x, y] = True
    return out & disc_mask(n)


def _as_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise DesignError(f"{where}: coordinate {value!r} is not a number")
    if not math.isfinite(float(value)):
        raise DesignError(f"{where}: coordinate {value!r} is not finite")
    if float(value) != int(value):
        raise DesignError(f"{where}: coordinate {value!r} is not an integer")
    return int(value)


def _check_fiber(fiber, where: str, n: int) -> Fiber:
    if isinstance(fiber, (str, bytes)) or not hasattr(fiber, "__len__") or len(fiber) != 4:
        raise DesignError(f"{where}: a fiber is [x0, y0, x1, y1], got {fiber!r}")
    coords = tuple(_as_int(v, where) for v in fiber)
    for end in (coords[:2], coords[2:]):
        if not all(0 <= v < n for v in end):
            raise OffGridError(f"{where} {list(coords)}: endpoint {list(end)} is off the {n}x{n} grid (valid "
                               f"0..{n - 1})")
    return coords


@dataclass(frozen=True)
class FiberPattern:
    """k_top fibers on the top face and k_bottom on the bottom face, as (x0, y0, x1, y1) integer tuples."""

    top: tuple[Fiber, ...] = ()
    bottom: tuple[Fiber, ...] = ()

    @classmethod
    def from_dict(cls, data, n: int = 50, name: str = "design") -> FiberPattern:
        """Validate a JSON-like dict; every error names the face and fiber number."""
        if isinstance(data, FiberPattern):
            data = data.to_dict()
        if not isinstance(data, dict):
            raise DesignError(f"{name}: a design is a dict with 'top' and 'bottom' lists, got {type(data).__name__}")
        unknown = set(data) - set(FACES) - METADATA_KEYS
        if unknown:
            raise DesignError(f"{name}: unknown key(s) {sorted(unknown)}; expected 'top' and 'bottom'")
        faces = {}
        for face in FACES:
            fibers = data.get(face, [])
            if isinstance(fibers, np.ndarray):
                fibers = fibers.tolist()
            if not isinstance(fibers, (list, tuple)):
                raise DesignError(f"{name}: '{face}' must be a list of [x0, y0, x1, y1], got {fibers!r}")
            faces[face] = tuple(_check_fiber(f, f"{name}: {face} fiber {k}", n) for k, f in enumerate(fibers))
        return cls(**faces)

    @classmethod
    def from_array(cls, top, bottom, n: int = 50) -> FiberPattern:
        return cls.from_dict({"top": np.asarray(top).tolist(), "bottom": np.asarray(bottom).tolist()}, n)

    def to_dict(self) -> dict:
        return {"top": [list(f) for f in self.top], "bottom": [list(f) for f in self.bottom]}

    def mask(self, face: str, n: int = 50) -> np.ndarray:
        """bool (n, n): the face's voxels that lie under a fiber (inside the disc)."""
        out = np.zeros((n, n), dtype=bool)
        for fiber in getattr(self, face):
            out |= fiber_mask(fiber, n)
        return out

    def mirrored_x(self, n: int = 50) -> FiberPattern:
        """The pattern reflected across the plane x = c (i -> n - 1 - i)."""
        flip = lambda f: (n - 1 - f[0], f[1], n - 1 - f[2], f[3])  # noqa: E731
        return FiberPattern(tuple(map(flip, self.top)), tuple(map(flip, self.bottom)))

    def swapped(self) -> FiberPattern:
        """Top fibers moved to the bottom face and bottom fibers to the top."""
        return FiberPattern(self.bottom, self.top)


def fiber_warnings(pattern: FiberPattern, n: int = 50, first: int = 0) -> list[str]:
    """What is wrong with fibers that cannot act as fibers: a zero-length one (one voxel, as a policy that
    has learned nothing may place) and one that misses the disc. Numbered from ``first``."""
    out = []
    for face in FACES:
        for k, f in enumerate(getattr(pattern, face), start=first):
            # Off the disc first: that is where the optimizers leave a spare fiber, a point at the grid's corner.
            if not fiber_mask(f, n).any():
                out.append(f"{face} fiber {k} {list(f)} misses the {n}-voxel disc and changes nothing")
            elif f[0] == f[2] and f[1] == f[3]:
                out.append(f"{face} fiber {k} {list(f)} has zero length: a single voxel, not a fiber")
    return out


def design_list(designs) -> list:
    """A batch of designs from one design (FiberPattern, dict or name) or a sequence of them; never empty."""
    if isinstance(designs, (FiberPattern, dict, str)):
        designs = [designs]
    designs = list(designs)
    if not designs:
        raise ValueError("need at least one design to simulate")
    return designs


def hand_saddle(n: int = 50) -> FiberPattern:
    """The paper's hand design (Fig. 3a): top fibers along x at rows j = 12, 25, 37 of 50, bottom ones along y.

    On other grids the rows scale with n (n = 25 gives rows 6, 12, 18, as in the reference run).
    """
    rows = [int(r * n / 50) for r in (12, 25, 37)] if n != 50 else [12, 25, 37]
    top = tuple((0, r, n - 1, r) for r in rows)
    bottom = tuple((r, 0, r, n - 1) for r in rows)
    return FiberPattern(top, bottom)


NAMED = {"hand_saddle": hand_saddle, "no_fibers": lambda n=50: FiberPattern()}


def load_designs(path, n: int = 50) -> list[FiberPattern]:
    """Read DESIGN.json: one pattern, a list of them, or a dict with a "designs" list (as best.json)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DesignError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise DesignError(f"{path}: not valid JSON ({exc})") from None
    if isinstance(data, dict) and "designs" in data:
        data = data["designs"]
    items = data if isinstance(data, list) else [data]
    if not items:
        raise DesignError(f"{path}: holds no design")
    return [FiberPattern.from_dict(d, n, name=f"{path.name} design {k}") for k, d in enumerate(items)]


def resolve(design, n: int = 50) -> FiberPattern:
    """A FiberPattern from a pattern, a dict, or a named pattern ('hand_saddle', 'no_fibers')."""
    if isinstance(design, FiberPattern):
        return FiberPattern.from_dict(design.to_dict(), n)
    if isinstance(design, str):
        if design not in NAMED:
            raise DesignError(f"unknown design name {design!r}; known: {sorted(NAMED)}")
        return NAMED[design](n)
    return FiberPattern.from_dict(design, n)
