"""CMA-ES through pycma on the fiber endpoints, with the GA's evaluation, run folder and seeds.

The genome is the 4 x 2k endpoint coordinates as one continuous vector with bounds [0, n - 1]; a
candidate is rounded to the grid to be simulated. One ``ask``/``tell`` per generation per trial, all
trials' candidates in one simulator call. Each trial samples from its own ``numpy`` Generator (given to
pycma as its ``randn``), so trials are independent and checkpoints resume exactly.

Rounding makes a converged strategy wasteful: once its steps are below a voxel, most of what it asks
rounds to designs it has simulated already, which cost no sheets but find nothing. A trial whose
generation holds at most ``restart_below`` of its population in new designs (or that pycma stops) starts a
fresh strategy from a new random mean, keeping its best so far.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .evaluate import Evaluator
from .ga import SearchConfig, evaluate_new, finish_generation, kept_best, trial_rngs

if TYPE_CHECKING:
    import cma


@dataclass(frozen=True, kw_only=True)
class CMAConfig(SearchConfig):
    """population is pycma's lambda: with 120 generations the GA's budget. sigma0_fraction: the initial step
    size, as a fraction of the grid. restart_below: a trial restarts from a new random mean after a
    generation in which at most this share of its candidates were designs it had not simulated (0: never;
    the candidates of a fresh strategy are all new)."""

    sigma0_fraction: float = 0.25
    restart_below: float = 0.25

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.restart_below < 1:
            raise ValueError(f"restart_below must be a share in [0, 1), got {self.restart_below!r}")


class GeneratorNormal:
    """pycma's ``randn(lam, N)`` drawn from one trial's Generator (picklable, unlike a lambda)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


@dataclass
class CMAState:
    generation: int
    strategies: list
    best_genomes: np.ndarray
    best_errors: np.ndarray
    best_tops: np.ndarray
    history: list
    memo: list
    evaluations: int
    restarts: list | None = None  # per trial: the generations after which it restarted (None: a checkpoint from before)


def to_genomes(x: np.ndarray, k: int, n: int) -> np.ndarray:
    return np.clip(np.rint(x), 0, n - 1).astype(np.int64).reshape(len(x), 2, k, 4)


class CMAES:
    name = "cmaes"

    def __init__(self, config: CMAConfig):
        self.config = config

    @property
    def new_per_generation(self) -> int:
        return self.config.population

    def start(self, evaluator: Evaluator) -> CMAState:
        c, n = self.config, evaluator.spec.diameter_voxels
        strategies = [self._strategy(GeneratorNormal(rng), n) for rng in trial_rngs(c.seed, c.trials, c.first_trial)]
        T = c.trials
        state = CMAState(-1, strategies, np.zeros((T, 2, c.fibers_per_face, 4), np.int64), np.full(T, np.inf),
                         np.zeros((T, n, n)), [], [dict() for _ in range(T)], 0, [[] for _ in range(T)])
        return self.step(state, evaluator)

    def _strategy(self, randn: GeneratorNormal, n: int) -> cma.CMAEvolutionStrategy:
        """A fresh strategy from a uniform random mean, drawing from the trial's Generator."""
        import cma  # here, not at the top: it takes about a second, which every command would pay

        c = self.config
        x0 = randn.rng.uniform(0, n - 1, size=8 * c.fibers_per_face)
        opts = {"bounds": [0, n - 1], "popsize": c.population, "seed": np.nan, "randn": randn,
                "verbose": -9, "verb_log": 0, "verb_disp": 0}
        return cma.CMAEvolutionStrategy(x0, c.sigma0_fraction * n, opts)

    def step(self, state: CMAState, evaluator: Evaluator) -> CMAState:
        c, n = self.config, evaluator.spec.diameter_voxels
        xs = [np.array(es.ask()) for es in state.strategies]
        genomes = [to_genomes(x, c.fibers_per_face, n) for x in xs]
        known = [len(memo) for memo in state.memo]
        errors, tops, new = evaluate_new(state.memo, genomes, evaluator, n)
        fresh = [len(memo) - k for memo, k in zip(state.memo, known)]  # each new design enters its trial's memo once
        if state.restarts is None:
            state.restarts = [[] for _ in state.strategies]
        for t, es in enumerate(state.strategies):
            # A diverged sheet (inf) is told as a large finite error, which pycma needs.
            es.tell(list(xs[t]), list(np.where(np.isfinite(errors[t]), errors[t], 1e3)))
            if c.restart_below > 0 and (fresh[t] <= c.restart_below * len(genomes[t]) or es.stop()):
                state.strategies[t] = self._strategy(es.opts["randn"], n)
                state.restarts[t].append(state.generation + 1)
        return finish_generation(state, genomes, errors, tops, new)

    def best(self, state: CMAState) -> list[dict]:
        return kept_best(state)

