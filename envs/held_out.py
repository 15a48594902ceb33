"""The fixed, seeded held-out set on which a learned designer is scored: shapes it was never trained on.

Six families, ``per_family`` targets each, in this order:

| family | what | in training? |
|---|---|---|
| ``saddle`` | the simulated saddle, turned by a random angle and scaled by 0.5-1 | the family, not these draws |
| ``monkey_saddle`` | x^3 - 3 x y^2, turned and scaled the same way | the family, not these draws |
| ``design`` | the simulated shape of a random design from a pool of its own seed | the family, never these designs |
| ``cylinder`` | a sheet bent one way, h = +-u^2 along a direction u at a random angle | never |
| ``twist`` | a sheet whose slope across v turns from -1 to +1 along u, h = v tanh(2u) | never |
| ``two_saddles`` | two saddles, each turned its own way under a Gaussian window, at the ends of a diameter | never |

A plain sum of two centred saddles is a saddle again, and a saddle moved off centre differs from one at the
centre only by a plane, hence the windows. The three analytic families are scaled like the others: their
least-squares plane is removed and their height span set to a random 0.5-1 of the simulated saddle's.
Every target is scored as a user's target is (``align="plane"``: offset and tilt removed), the way
``fibersheet design --target heldout.npy`` and ``fibersheet evolve --target heldout.npy`` score it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane
from sim.targets import saddle, unit_coords

from .targets import TargetDistribution

FAMILIES = ("saddle", "monkey_saddle", "design", "cylinder", "twist", "two_saddles")
ANALYTIC = ("cylinder", "twist", "two_saddles")
# How the held-out targets are scored (sim.metrics.simulation_error's align).
ALIGN = "plane"


@dataclass(frozen=True)
class HeldOutTarget:
    """name: "family-i"; heights: float64 (n, n), metres, NaN outside the disc; params: how it was drawn."""

    name: str
    family: str
    heights: np.ndarray
    params: dict


def _analytic(family: str, rng: np.random.Generator, n: int) -> tuple[np.ndarray, dict]:
    """The unscaled shape f(x, y) on the unit grid and its parameters."""
    x, y = unit_coords(n)
    phi = float(rng.uniform(0, np.pi))
    u, v = x * np.cos(phi) + y * np.sin(phi), -x * np.sin(phi) + y * np.cos(phi)
    if family == "cylinder":
        sign = float(rng.choice([-1.0, 1.0]))
        return sign * u ** 2, {"angle": phi, "sign": sign}
    if family == "twist":
        return v * np.tanh(2 * u), {"angle": phi}
    thetas = rng.uniform(0, np.pi, size=2)
    f = np.zeros_like(x)
    for side, theta in zip((1, -1), thetas):
        du, dv = u - side * 0.45, v
        a, b = du * np.cos(theta) + dv * np.sin(theta), -du * np.sin(theta) + dv * np.cos(theta)
        f += np.exp(-(du ** 2 + dv ** 2) / (2 * 0.4 ** 2)) * (a ** 2 - b ** 2)
    return f, {"angle": phi, "saddle_angles": thetas.tolist()}


def analytic_target(family: str, rng: np.random.Generator, spec: SheetSpec, saddle_span_m: float):
    """An analytic target (n, n) metres: plane removed, height span a random 0.5-1 of ``saddle_span_m``."""
    n = spec.diameter_voxels
    f, params = _analytic(family, rng, n)
    inside = disc_mask(n)
    flat = remove_plane(f[inside], plane_basis(n, inside))
    scale = float(rng.uniform(0.5, 1.0))
    out = np.full((n, n), np.nan)
    out[inside] = flat * scale * saddle_span_m / (flat.max() - flat.min())
    return out, {**params, "scale": scale}


def held_out_set(spec: SheetSpec = SheetSpec(), *, per_family: int = 2, seed: int = 2024, fibers_per_face: int = 5,
                 relax: RelaxConfig = RelaxConfig(), device: str = "cpu") -> list[HeldOutTarget]:
    """The held-out targets, ``per_family`` of each family in FAMILIES order; the same arguments give the same
    set. Simulates the saddle (cached per process) and 4 * per_family random designs for the design family."""
    if not isinstance(per_family, int) or per_family < 1:
        raise ValueError(f"per_family must be a positive integer, got {per_family!r}")
    streams = np.random.SeedSequence(seed, spawn_key=(13,)).spawn(len(FAMILIES))
    # The designs come from a pool of their own seed: never one the training pool (seed 12345) holds.
    pool_seed = int(np.random.SeedSequence(seed, spawn_key=(17,)).generate_state(1)[0])
    dist = TargetDistribution(spec=spec, fibers_per_face=fibers_per_face, pool_size=4 * per_family,
                              pool_seed=pool_seed, relax=relax, device=device)
    ref = saddle(spec, relax, device)
    span = float(np.nanmax(ref) - np.nanmin(ref))
    out = []
    for family, stream in zip(FAMILIES, streams):
        rng = np.random.default_rng(stream)
        for i in range(per_family):
            if family in ANALYTIC:
                heights, params = analytic_target(family, rng, spec, span)
            elif family == "design":
                pool = dist.pool()
                if i >= len(pool):
                    raise ValueError(f"only {len(pool)} of {dist.pool_size} held-out random designs settled with "
                                     f"enough relief; ask for fewer per family than {per_family}")
                heights, params = pool[i].copy(), {"pool_seed": pool_seed, "index": i}
            else:
                heights, params = dist.draw(family, rng)
            out.append(HeldOutTarget(f"{family}-{i}", family, heights, params))
    return out


def describe(per_family: int, seed: int) -> dict:
    """The held-out set's definition, for a model card."""
    return {"families": list(FAMILIES), "never_in_training": list(ANALYTIC), "per_family": per_family,
            "seed": seed, "count": per_family * len(FAMILIES), "scoring": ALIGN}
