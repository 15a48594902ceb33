"""nevergrad's portfolio optimizer (NGOpt) on the GA's encoding: an outside reference a user might pick.

The genome's 8k endpoint coordinates are one integer-cast array in [0, n - 1]; NGOpt is told the whole
budget (population x generations per trial) and ``population`` workers, so it picks its algorithm for a
batched problem. One ask/tell round of ``population`` candidates per generation, all trials in one
simulator call. Each trial's parametrization draws from its own seed, so trials are independent and a
pickled state resumes exactly. Needs the optional extra: ``pip install -e ".[ngopt]"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cmaes import to_genomes
from .evaluate import Evaluator
from .ga import SearchConfig, evaluate_new, finish_generation, kept_best, trial_seeds


@dataclass(frozen=True, kw_only=True)
class NGConfig(SearchConfig):
    population: int = 48
    generations: int = 50


def _nevergrad():
    try:
        import nevergrad
    except ImportError:
        raise ValueError('method ngopt needs nevergrad: pip install -e ".[ngopt]"') from None
    return nevergrad


@dataclass
class NGState:
    generation: int
    optimizers: list
    best_genomes: np.ndarray
    best_errors: np.ndarray
    best_tops: np.ndarray
    history: list
    memo: list
    evaluations: int


class NGOpt:
    name = "ngopt"

    def __init__(self, config: NGConfig):
        _nevergrad()  # a missing extra is reported before a run folder is made
        self.config = config

    @property
    def new_per_generation(self) -> int:
        return self.config.population

    def start(self, evaluator: Evaluator) -> NGState:
        ng = _nevergrad()
        c, n = self.config, evaluator.spec.diameter_voxels
        optimizers = []
        for seq in trial_seeds(c.seed, c.trials, c.first_trial):
            param = ng.p.Array(shape=(8 * c.fibers_per_face,), lower=0, upper=n - 1).set_integer_casting()
            param.random_state = np.random.RandomState(seq.generate_state(1)[0])
            optimizers.append(ng.optimizers.NGOpt(parametrization=param, budget=c.population * c.generations,
                                                  num_workers=c.population))
        T = c.trials
        state = NGState(-1, optimizers, np.zeros((T, 2, c.fibers_per_face, 4), np.int64), np.full(T, np.inf),
                        np.zeros((T, n, n)), [], [{} for _ in range(T)], 0)
        return self.step(state, evaluator)

    def step(self, state: NGState, evaluator: Evaluator) -> NGState:
        c, n = self.config, evaluator.spec.diameter_voxels
        asked = [[opt.ask() for _ in range(c.population)] for opt in state.optimizers]
        genomes = [to_genomes(np.array([a.value for a in cands]), c.fibers_per_face, n) for cands in asked]
        errors, tops, new = evaluate_new(state.memo, genomes, evaluator, n)
        for t, opt in enumerate(state.optimizers):
            for cand, err in zip(asked[t], errors[t]):
                opt.tell(cand, float(err) if np.isfinite(err) else 1e3)
        return finish_generation(state, genomes, errors, tops, new)

    def best(self, state: NGState) -> list[dict]:
        return kept_best(state)
