"""Score fiber genomes against a target with one batched simulator call."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim import FiberPattern, RelaxConfig, SheetSpec, simulate
from sim.metrics import simulation_error

TOP, BOTTOM = 0, 1


def genome_to_pattern(genome: np.ndarray) -> FiberPattern:
    """genome: int (2, k, 4): [face (0 top, 1 bottom), fiber, (x0, y0, x1, y1)]."""
    g = np.asarray(genome, dtype=np.int64)
    return FiberPattern(tuple(map(tuple, g[TOP].tolist())), tuple(map(tuple, g[BOTTOM].tolist())))


@dataclass
class Scores:
    """errors: (M,), inf for a sheet that diverged; tops: (M, n, n) metres; converged, diverged: (M,)."""

    errors: np.ndarray
    tops: np.ndarray
    converged: np.ndarray
    diverged: np.ndarray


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
            return Scores(empty, np.zeros((0, n, n)), empty.astype(bool), empty.astype(bool))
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
        return Scores(errors, tops, converged, diverged)
