"""A seeded distribution of target shapes, so a policy can learn to design for shapes it has never seen.

Each draw picks one of three families with equal probability:

- ``saddle``: the simulated hand-saddle shape, rotated in the plane by a uniform angle and scaled by a
  uniform factor in ``scale_range``;
- ``monkey_saddle``: x^3 - 3 x y^2 with the same random rotation and scaling (normalized to the saddle's
  height range before scaling);
- ``design``: the simulated shape of a random fiber design (k fibers per face, each a row or column chord
  or a fiber with uniform endpoints, half and half), taken from a pool of ``pool_size`` designs simulated
  once, in one batch, when first needed. Shapes whose height span is under ``min_relief`` of the saddle's
  are left out of the pool: a nearly flat target makes Eq. 1's denominator tiny and its errors huge.

Draws take a ``numpy.random.Generator``, so the env's ``np_random`` makes them reproducible. ``held_out``
draws a fixed validation set from the same families; ``envs.held_out`` holds the held-out test set, which
adds shapes of kinds never drawn here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.ndimage import map_coordinates, spline_filter

from sim import FiberPattern, RelaxConfig, SheetSpec, simulate
from sim.grid import disc_mask
from sim.targets import monkey_saddle, saddle

FAMILIES = ("saddle", "monkey_saddle", "design")


@lru_cache(maxsize=8)
def _centred_grid(n: int):
    c = (n - 1) / 2.0
    i, j = np.meshgrid(np.arange(n) - c, np.arange(n) - c, indexing="ij")
    return i, j, disc_mask(n)


def rotate_disc(heights: np.ndarray, angle: float, coefficients: np.ndarray | None = None) -> np.ndarray:
    """The height map turned by ``angle`` radians about the disc centre (cubic interpolation).

    coefficients: ``spline_filter`` of the height map (NaN filled with 0), to skip the filter when the same map
    is turned many times."""
    n = heights.shape[0]
    c = (n - 1) / 2.0
    di, dj, disc = _centred_grid(n)
    ca, sa = np.cos(angle), np.sin(angle)
    src = [c + ca * di + sa * dj, c - sa * di + ca * dj]
    if coefficients is None:
        coefficients = spline_filter(np.where(np.isfinite(heights), heights, 0.0), order=3, mode="nearest")
    out = map_coordinates(coefficients, src, order=3, mode="nearest", prefilter=False)
    return np.where(disc, out, np.nan)


def random_designs(rng: np.random.Generator, count: int, k: int, n: int) -> list[FiberPattern]:
    """``count`` designs of k fibers per face: each fiber, with probability 1/2, a row or column chord between
    two uniform points, else a fiber with uniform endpoints (mostly stepped, so weak: see bench/NOTES.md)."""
    designs = []
    for _ in range(count):
        faces = []
        for _face in range(2):
            fibers = []
            for _f in range(k):
                if rng.random() < 0.5:
                    line, (a, b) = int(rng.integers(0, n)), sorted(rng.integers(0, n, size=2).tolist())
                    fibers.append((a, line, b, line) if rng.random() < 0.5 else (line, a, line, b))
                else:
                    fibers.append(tuple(rng.integers(0, n, size=4).tolist()))
            faces.append(tuple(fibers))
        designs.append(FiberPattern(*faces))
    return designs


def settled_shapes(designs: list[FiberPattern], spec: SheetSpec, relax: RelaxConfig, device: str,
                   min_relief: float) -> tuple[np.ndarray, np.ndarray]:
    """(tops (m, n, n) metres, kept (m,) indices into designs): the simulated shapes of the designs that settled
    with a height span of at least ``min_relief`` of the saddle's, in one batch."""
    result = simulate(designs, spec=spec, config=relax, device=device)
    ref = saddle(spec, relax, device)
    span = np.nanmax(result.top, axis=(1, 2)) - np.nanmin(result.top, axis=(1, 2))
    keep = result.converged & ~result.diverged
    keep[keep] &= span[keep] >= min_relief * (np.nanmax(ref) - np.nanmin(ref))
    return result.top[keep], np.flatnonzero(keep)


@dataclass(kw_only=True)
class TargetDistribution:
    spec: SheetSpec = field(default_factory=SheetSpec)
    fibers_per_face: int = 5
    scale_range: tuple[float, float] = (0.5, 1.0)
    pool_size: int = 64
    pool_seed: int = 12345
    min_relief: float = 0.2
    relax: RelaxConfig = field(default_factory=RelaxConfig)
    device: str = "cpu"

    def __post_init__(self):
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"scale_range must satisfy 0 < low <= high, got {self.scale_range}")
        if not isinstance(self.pool_size, int) or self.pool_size < 1:
            raise ValueError(f"pool_size must be a positive integer, got {self.pool_size!r}")
        if not 0 <= self.min_relief < 1:
            raise ValueError(f"min_relief must be a fraction in [0, 1), got {self.min_relief!r}")
        self._pool = None
        self._bases = {}

    def describe(self) -> dict:
        """The distribution's settings, for a model card."""
        return {"families": list(FAMILIES), "scale_range": list(self.scale_range), "pool_size": self.pool_size,
                "pool_seed": self.pool_seed, "min_relief": self.min_relief,
                "pool_kept": None if self._pool is None else len(self._pool)}

    def _base(self, family: str) -> tuple[np.ndarray, np.ndarray]:
        """The family's unrotated shape and its spline coefficients (for ``rotate_disc``)."""
        if family not in self._bases:
            shape = (saddle if family == "saddle" else monkey_saddle)(self.spec, self.relax, self.device)
            self._bases[family] = shape, spline_filter(np.nan_to_num(shape), order=3, mode="nearest")
        return self._bases[family]

    def pool(self) -> np.ndarray:
        """float (m, n, n): the random designs' simulated top heights (settled, with enough relief)."""
        if self._pool is None:
            n = self.spec.diameter_voxels
            designs = random_designs(np.random.default_rng(self.pool_seed), self.pool_size, self.fibers_per_face, n)
            self._pool = settled_shapes(designs, self.spec, self.relax, self.device, self.min_relief)[0]
        return self._pool

    def draw(self, family: str, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """One target of ``family`` (n, n) metres, NaN outside the disc, and how it was drawn."""
        if family == "design":
            pool = self.pool()
            if len(pool):
                k = int(rng.integers(len(pool)))
                return pool[k].copy(), {"family": "design", "index": k}
            family = "saddle"  # every pool design was flat or unsettled
        if family not in FAMILIES:
            raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")
        angle = float(rng.uniform(0, 2 * np.pi))
        scale = float(rng.uniform(*self.scale_range))
        shape, coefficients = self._base(family)
        return scale * rotate_disc(shape, angle, coefficients), {"family": family, "angle": angle, "scale": scale}

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """One target from a uniformly drawn family."""
        return self.draw(FAMILIES[int(rng.integers(len(FAMILIES)))], rng)

    def held_out(self, count: int, seed: int = 2024) -> list[np.ndarray]:
        """``count`` draws from a seed stream of their own, apart from any env's: a fixed validation set of the
        training families (its designs come from the training pool; ``envs.held_out`` has unseen ones)."""
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
        return [self.sample(rng)[0] for _ in range(count)]
