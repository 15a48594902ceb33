"""Score fiber genomes against a target with one batched simulator call."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter

from sim import FiberPattern, RelaxConfig, SheetSpec, simulate
from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane, simulation_error

CURVATURE_SIGMA = 1.0  # voxels: a fiber bends the sheet over about its own width

TOP, BOTTOM = 0, 1


def genome_to_pattern(genome: np.ndarray) -> FiberPattern:
    """genome: int (2, k, 4): [face (0 top, 1 bottom), fiber, (x0, y0, x1, y1)]."""
    g = np.asarray(genome, dtype=np.int64)
    return FiberPattern(tuple(map(tuple, g[TOP].tolist())), tuple(map(tuple, g[BOTTOM].tolist())))


def second_derivatives(fields: np.ndarray, disc: np.ndarray, sigma: float) -> np.ndarray:
    """(..., 3, n, n): d2/dx2, d2/dy2 and d2/dxdy of ``fields`` (..., n, n) per voxel squared, by derivatives of
    a Gaussian of ``sigma`` voxels; only the fields' values on ``disc`` are read."""
    fields = np.asarray(fields, np.float64)
    # Continue each field past the rim with its nearest disc value so the derivatives see no false edge.
    idx = distance_transform_edt(~disc, return_distances=False, return_indices=True)
    filled = fields[..., idx[0], idx[1]]
    lead = (0,) * (filled.ndim - 2)
    return np.stack([gaussian_filter(filled, (*lead, sigma, sigma), order=(*lead, *order), mode="nearest")
                     for order in ((2, 0), (0, 2), (1, 1))], axis=-3)


def curvature_errors(tops: np.ndarray, target: np.ndarray, sigma: float = CURVATURE_SIGMA) -> np.ndarray:
    """(M,): how far the curvature of each of ``tops`` (M, n, n) is from the target's (n, n, NaN off the
    disc): the L1 miss of (hxx, hyy, sqrt(2) hxy) over the disc over the target's own. Each shape's own
    offset and tilt are removed first (the rim's continuation would otherwise bend a tilted plane). A fiber
    bends the sheet where it lies, so this rewards a design for the fibers it has right more locally than
    the height error, which sums every fiber's miss over the whole disc."""
    n = target.shape[-1]
    disc = disc_mask(n)
    basis = plane_basis(n, disc)

    def curvature(fields):
        flat = np.zeros(fields.shape)
        flat[..., disc] = remove_plane(fields[..., disc], basis)
        return second_derivatives(flat, disc, sigma)[..., disc] * np.array([1.0, 1.0, np.sqrt(2.0)])[:, None]

    want = curvature(np.asarray(target, np.float64))
    got = curvature(np.asarray(tops, np.float64))
    scale = np.abs(want).sum()
    if not scale > 0:
        return np.zeros(len(tops))
    return np.abs(got - want).sum(axis=(-2, -1)) / scale


@dataclass
class Scores:
    """errors: (M,), inf for a sheet that diverged; tops: (M, n, n) metres; converged, diverged: (M,);
    target: (n, n), what they were scored against."""

    errors: np.ndarray
    tops: np.ndarray
    converged: np.ndarray
    diverged: np.ndarray
    target: np.ndarray | None = None

    def part(self, start: int, stop: int) -> Scores:
        """The scores of sheets start..stop - 1 (one trial's share of a batch)."""
        return Scores(self.errors[start:stop], self.tops[start:stop], self.converged[start:stop],
                      self.diverged[start:stop], self.target)

    def curvature(self) -> np.ndarray:
        """(M,): ``curvature_errors`` of the tops, inf for a sheet that diverged; computed on request, since
        only a search that ranks by curvature needs it."""
        out = np.full(len(self.errors), np.inf)
        ok = np.isfinite(self.errors)
        if ok.any():
            out[ok] = curvature_errors(self.tops[ok], self.target)
        return out


class Evaluator:
    """Simulates genomes against one target; counts every sheet it simulates.

    align: how ``simulation_error`` scores them: None, the paper's literal Eq. 1 (for its named targets), or
    "plane", with the least-squares offset and tilt between sheet and target removed (for a user's target;
    ``sim.targets.alignment_for`` picks).
    """

    def __init__(self, target: np.ndarray, spec: SheetSpec, config: RelaxConfig = RelaxConfig(),
                 device: str = "cpu", align: str | None = None):
        simulation_error(target, target, align=align)  # a bad align, or a target it cannot score, fails here
        self.target = target
        self.align = align
        self.spec = spec
        self.config = config
        self.device = device
        self.evaluations = 0
        # Wall seconds spent inside the simulator and the most steps any sheet took, since the last take_timing().
        self.sim_seconds = 0.0
        self.steps_max = 0

    def take_timing(self) -> dict:
        """The simulator's share since the last call: {"sim_s", "steps_max"}; resets both."""
        out = {"sim_s": self.sim_seconds, "steps_max": self.steps_max}
        self.sim_seconds, self.steps_max = 0.0, 0
        return out

    def __call__(self, genomes: np.ndarray) -> Scores:
        genomes = np.asarray(genomes)
        n = self.spec.diameter_voxels
        if len(genomes) == 0:
            empty = np.zeros(0)
            return Scores(empty, np.zeros((0, n, n)), empty.astype(bool), empty.astype(bool), self.target)
        t0 = time.perf_counter()
        result = simulate([genome_to_pattern(g) for g in genomes], spec=self.spec, config=self.config,
                          device=self.device)
        self.sim_seconds += time.perf_counter() - t0
        self.steps_max = max(self.steps_max, int(result.steps.max()))
        self.evaluations += len(genomes)
        return self.score(result.top, result.converged, result.diverged)

    def score(self, tops: np.ndarray, converged: np.ndarray, diverged: np.ndarray) -> Scores:
        """Scores for settled tops (M, n, n), metres, simulated elsewhere (one batch for several targets)."""
        errors = np.full(len(tops), np.inf)
        ok = ~diverged
        if ok.any():
            errors[ok] = simulation_error(tops[ok], self.target, align=self.align)
        return Scores(errors, tops, converged, diverged, self.target)
