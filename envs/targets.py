"""A seeded distribution of target shapes, so a policy can learn to design for shapes it has never seen.

Each draw picks one of three families with equal probability:

- ``saddle``: the simulated hand-saddle shape, rotated in the plane by a uniform angle and scaled by a
  uniform factor in ``scale_range``;
- ``monkey_saddle``: x^3 - 3 x y^2 with the same random rotation and scaling (normalized to the saddle's
  height range before scaling);
- ``design``: the simulated shape of a random fiber design (endpoints uniform over the grid, k per face),
  taken from a pool of ``pool_size`` designs simulated once, in one batch, when first needed.

Draws take a ``numpy.random.Generator``, so the env's ``np_random`` makes them reproducible; a fixed
held-out set comes from ``held_out(count, seed)``, whose seed stream is separate from any env's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import map_coordinates

from sim import FiberPattern, RelaxConfig, SheetSpec, simulate
from sim.grid import disc_mask
from sim.targets import monkey_saddle, saddle

FAMILIES = ("saddle", "monkey_saddle", "design")


def rotate_disc(heights: np.ndarray, angle: float) -> np.ndarray:
    """The height map turned by ``angle`` radians about the disc centre (cubic interpolation)."""
    n = heights.shape[0]
    c = (n - 1) / 2.0
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    ca, sa = np.cos(angle), np.sin(angle)
    src_i = c + ca * (i - c) + sa * (j - c)
    src_j = c - sa * (i - c) + ca * (j - c)
    filled = np.where(np.isfinite(heights), heights, 0.0)
    out = map_coordinates(filled, [src_i, src_j], order=3, mode="nearest")
    return np.where(disc_mask(n), out, np.nan)


@dataclass
class TargetDistribution:
    spec: SheetSpec = field(default_factory=SheetSpec)
    fibers_per_face: int = 5
    scale_range: tuple[float, float] = (0.5, 1.0)
    pool_size: int = 16
    pool_seed: int = 12345
    relax: RelaxConfig = field(default_factory=RelaxConfig)
    device: str = "cpu"

    def __post_init__(self):
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"scale_range must satisfy 0 < low <= high, got {self.scale_range}")
        if self.pool_size < 1:
            raise ValueError(f"pool_size must be positive, got {self.pool_size}")
        self._pool = None

    def _base(self, family: str) -> np.ndarray:
        if family == "saddle":
            return saddle(self.spec, self.relax, self.device)
        return monkey_saddle(self.spec, self.relax, self.device)

    def pool(self) -> np.ndarray:
        """float (pool_size, n, n): the random designs' simulated top heights (settled sheets only)."""
        if self._pool is None:
            n = self.spec.diameter_voxels
            rng = np.random.default_rng(self.pool_seed)
            ends = rng.integers(0, n, size=(self.pool_size, 2, self.fibers_per_face, 4))
            designs = [FiberPattern(tuple(map(tuple, e[0].tolist())), tuple(map(tuple, e[1].tolist()))) for e in ends]
            result = simulate(designs, spec=self.spec, config=self.relax, device=self.device)
            keep = result.converged & ~result.diverged
            self._pool = result.top[keep] if keep.any() else result.top[:0]
        return self._pool

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """One target (n, n) metres, NaN outside the disc, and a description of how it was drawn."""
        family = FAMILIES[int(rng.integers(len(FAMILIES)))]
        if family == "design" and len(self.pool()) > 0:
            k = int(rng.integers(len(self.pool())))
            return self.pool()[k].copy(), {"family": "design", "index": k}
        if family == "design":
            family = "saddle"
        angle = float(rng.uniform(0, 2 * np.pi))
        scale = float(rng.uniform(*self.scale_range))
        return scale * rotate_disc(self._base(family), angle), {"family": family, "angle": angle, "scale": scale}

    def held_out(self, count: int, seed: int = 2024) -> list[np.ndarray]:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
        return [self.sample(rng)[0] for _ in range(count)]
