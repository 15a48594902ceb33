"""The paper's genetic algorithm (§II.D): elitism of one, two-way tournaments, one endpoint mutation.

Trials run in lockstep so one simulator call holds every trial's new individuals, but each trial draws
from its own seed stream (trial t: ``SeedSequence(seed).spawn(...)[t]``), so a trial's result does not
depend on how many trials run beside it; ``first_trial`` starts a run further along the same streams, so
trial 1 alone equals trial 1 of a two-trial run (``compare --ray`` runs a seed per cell this way).
Fibers whose pixels all fall outside the disc stay in the genome as inert fibers (no voxel changes);
mutation can later bring them back onto the sheet.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .evaluate import Evaluator


@dataclass(frozen=True, kw_only=True)
class SearchConfig:
    """Settings every optimizer shares; its own dataclass adds the rest."""

    fibers_per_face: int = 5
    population: int = 20
    generations: int = 120
    trials: int = 1
    seed: int = 0
    # This run's trials are trials first_trial .. first_trial + trials - 1 of the seed's streams.
    first_trial: int = 0

    def __post_init__(self):
        for name in ("fibers_per_face", "population", "generations", "trials"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.population < 2:
            raise ValueError(f"population must be at least 2 (one elite and one offspring), got {self.population}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.first_trial, int) or isinstance(self.first_trial, bool) or self.first_trial < 0:
            raise ValueError(f"first_trial must be a non-negative integer, got {self.first_trial!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, kw_only=True)
class GAConfig(SearchConfig):
    """The paper's GA: population 20, 120 generations (the initial one included), one elite."""


def record_history(history: list, generation: int, best: np.ndarray, errors: np.ndarray, evaluations: int):
    """One row per trial: best error so far, mean error of the generation's finite errors."""
    for t in range(len(best)):
        finite = errors[t][np.isfinite(errors[t])]
        history.append({"trial": t, "generation": generation, "best_error": float(best[t]),
                        "mean_error": float(finite.mean()) if len(finite) else float("inf"),
                        "evaluations": evaluations})


def finish_generation(state, genomes, errors, tops, new: int):
    """For methods that keep each trial's best apart (best_errors, best_genomes, best_tops): take a
    generation's lowest error where it beats the best so far, count its new sheets, record its history.
    Only a new genome can beat the best so far, so a repeat's top (NaN from evaluate_new) is never taken."""
    for t in range(len(errors)):
        k = int(np.argmin(errors[t]))
        if errors[t, k] < state.best_errors[t]:
            state.best_errors[t], state.best_genomes[t], state.best_tops[t] = errors[t, k], genomes[t][k], tops[t, k]
    state.generation += 1
    state.evaluations += new
    record_history(state.history, state.generation, state.best_errors, errors, state.evaluations)
    return state


def kept_best(state) -> list[dict]:
    """Per trial: the best genome so far, its error and top heights, from best_genomes/_errors/_tops."""
    return [{"genome": state.best_genomes[t], "error": float(state.best_errors[t]), "top": state.best_tops[t]}
            for t in range(len(state.best_errors))]


def trial_seeds(seed: int, trials: int, first: int = 0) -> list[np.random.SeedSequence]:
    """Trial first + t's seed: the child ``SeedSequence(seed).spawn(first + trials)[first + t]``, built directly."""
    return [np.random.SeedSequence(seed, spawn_key=(first + t,)) for t in range(trials)]


def trial_rngs(seed: int, trials: int, first: int = 0) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in trial_seeds(seed, trials, first)]


def random_genomes(rng: np.random.Generator, count: int, k: int, n: int) -> np.ndarray:
    """int (count, 2, k, 4): endpoints uniform over the whole n x n grid."""
    return rng.integers(0, n, size=(count, 2, k, 4))


def mutate(rng: np.random.Generator, genome: np.ndarray, n: int) -> np.ndarray:
    """Copy of genome with one of its 4k endpoints redrawn uniformly over the grid."""
    child = genome.copy()
    face, fiber, end = rng.integers(0, 2), rng.integers(0, genome.shape[1]), rng.integers(0, 2)
    child[face, fiber, 2 * end: 2 * end + 2] = rng.integers(0, n, size=2)
    return child


def tournament(rng: np.random.Generator, errors: np.ndarray) -> int:
    """Two-way tournament with replacement: the index of the lower error of two uniform draws."""
    a, b = rng.integers(0, len(errors), size=2)
    return int(a if errors[a] <= errors[b] else b)


def next_generation(rng, population, errors, n):
    """The elite (lowest error, first on ties) unchanged at index 0, then p - 1 mutated tournament winners."""
    elite = int(np.argmin(errors))
    children = [mutate(rng, population[tournament(rng, errors)], n) for _ in range(len(population) - 1)]
    return elite, np.concatenate([population[elite][None], np.stack(children)])


@dataclass
class GAState:
    """Everything needed to resume: populations (T, p, 2, k, 4), errors (T, p), tops (T, p, n, n),
    RNG states, the generation just finished, the history, and each trial's memo (genome -> error)."""

    generation: int
    population: np.ndarray
    errors: np.ndarray
    tops: np.ndarray
    rngs: list
    history: list
    memo: list
    evaluations: int


def _key(genome: np.ndarray) -> bytes:
    return np.ascontiguousarray(genome, dtype=np.int16).tobytes()


def evaluate_new(memo, genomes_per_trial, evaluator: Evaluator, n, known=None):
    """Errors (T, p) and tops (T, p, n, n) for each trial's genomes, and how many were new.

    Only genomes never evaluated before are counted and simulated, all trials' in one batch. ``memo[t]``
    maps each genome trial t ever evaluated to its error alone: keeping every sheet's heights as well
    made each checkpoint hundreds of MB by the end of a run. ``known[t]`` (genome key -> top), the tops
    at hand such as the current population's, supplies a repeat's top; a repeat whose top is not known
    is simulated again, uncounted, which gives the same top since a sheet settles the same in any batch.
    With ``known=None`` the caller needs no tops of repeats, and they come back as NaN.
    """
    keys = [[_key(g) for g in genomes] for genomes in genomes_per_trial]
    tops = np.full((len(genomes_per_trial), len(genomes_per_trial[0]), n, n), np.nan)
    todo, where, again = [], [], []
    for t, genomes in enumerate(genomes_per_trial):
        for k, (g, key) in enumerate(zip(genomes, keys[t])):
            if key not in memo[t]:
                todo.append(g)
                where.append((t, k))
            elif known is not None and key in known[t]:
                tops[t, k] = known[t][key]
            elif known is not None:
                again.append((t, k))
    batch = todo + [genomes_per_trial[t][k] for t, k in again]
    scores = evaluator(np.array(batch) if batch else np.zeros((0,)))
    for (t, k), err, top in zip(where, scores.errors, scores.tops):
        memo[t][keys[t][k]] = float(err)
        tops[t, k] = top
    for (t, k), top in zip(again, scores.tops[len(todo):]):
        tops[t, k] = top
    errors = np.array([[memo[t][key] for key in trial_keys] for t, trial_keys in enumerate(keys)])
    return errors, tops, len(todo)


def known_tops(population: np.ndarray, tops: np.ndarray) -> list[dict]:
    """Per trial: genome key -> top, for a population (T, p, ...) and its tops (T, p, n, n)."""
    return [{_key(g): top for g, top in zip(genomes, trial_tops)} for genomes, trial_tops in zip(population, tops)]


def start(config: GAConfig, evaluator: Evaluator) -> GAState:
    n = evaluator.spec.diameter_voxels
    rngs = trial_rngs(config.seed, config.trials, config.first_trial)
    population = np.stack([random_genomes(r, config.population, config.fibers_per_face, n) for r in rngs])
    memo = [{} for _ in rngs]
    errors, tops, new = evaluate_new(memo, population, evaluator, n, known=[{} for _ in rngs])
    state = GAState(0, population, errors, tops, rngs, [], memo, new)
    _record(state)
    return state


def step(state: GAState, evaluator: Evaluator) -> GAState:
    """Advance every trial by one generation."""
    n = evaluator.spec.diameter_voxels
    population = np.stack([next_generation(r, p, e, n)[1]
                           for r, p, e in zip(state.rngs, state.population, state.errors)])
    errors, tops, new = evaluate_new(state.memo, population, evaluator, n,
                                     known=known_tops(state.population, state.tops))
    state.generation += 1
    state.population, state.errors, state.tops = population, errors, tops
    state.evaluations += new
    _record(state)
    return state


def _record(state: GAState):
    record_history(state.history, state.generation, state.errors.min(axis=1), state.errors, state.evaluations)


class GA:
    """The method interface shared by every optimizer's run folder (see ``optim.run``)."""

    name = "ga"

    def __init__(self, config: GAConfig):
        self.config = config

    @property
    def new_per_generation(self) -> int:
        return self.config.population - 1

    def start(self, evaluator: Evaluator) -> GAState:
        return start(self.config, evaluator)

    def step(self, state: GAState, evaluator: Evaluator) -> GAState:
        return step(state, evaluator)

    def best(self, state: GAState) -> list[dict]:
        """Per trial: the best genome so far, its error and top heights (the elite)."""
        k = state.errors.argmin(axis=1)
        return [{"genome": state.population[t, k[t]], "error": float(state.errors[t, k[t]]), "top": state.tops[t, k[t]]}
                for t in range(len(k))]
