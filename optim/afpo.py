"""Age-fitness Pareto optimization (Schmidt & Lipson 2011), the paper's §III.C remedy for premature convergence.

Each generation every individual ages by one; p - 1 children are mutated copies (the GA's one-endpoint
mutation) of uniformly drawn parents and inherit their parent's age; one random newcomer of age 0 joins.
Of the 2p individuals, p survive by non-dominated sorting on (age, error, extra objectives...), front by
front, the last front cut by error. Optional extra objectives, all minimized: ``length`` (fiber voxels
on the disc, both faces), ``count`` (fibers that touch the disc) and ``crossings`` (pairs of fibers on
one face that share a voxel). With extras, ``best.json`` holds each trial's Pareto front on
(error, extras) instead of one design.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.fibers import fiber_mask

from .evaluate import Evaluator, genome_to_pattern
from .ga import SearchConfig, evaluate_new, known_tops, mutate, random_genomes, record_history, trial_rngs

EXTRAS = ("length", "count", "crossings")


@dataclass(frozen=True, kw_only=True)
class AFPOConfig(SearchConfig):
    objectives: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        unknown = set(self.objectives) - set(EXTRAS)
        if unknown:
            raise ValueError(f"unknown objective(s) {sorted(unknown)}; choose from {list(EXTRAS)}")

    def to_dict(self):
        return {**super().to_dict(), "objectives": list(self.objectives)}


def extra_objectives(genome: np.ndarray, names, n: int) -> np.ndarray:
    """The extra objectives of one genome: fiber voxels (each fiber counted whole, as material used),
    fibers touching the disc, and same-face pairs of fibers that share a voxel."""
    pattern = genome_to_pattern(genome)
    masks = {face: [fiber_mask(f, n) for f in getattr(pattern, face)] for face in ("top", "bottom")}
    values = {
        "length": sum(int(m.sum()) for ms in masks.values() for m in ms),
        "count": sum(int(m.any()) for ms in masks.values() for m in ms),
        "crossings": sum(int((ms[a] & ms[b]).any()) for ms in masks.values() for a in range(len(ms)) for b in range(a)),
    }
    return np.array([values[name] for name in names], dtype=np.float64)


def dominates(a: np.ndarray, b: np.ndarray) -> bool:
    """a Pareto-dominates b (all objectives minimized): no worse in all, better in one."""
    return bool(np.all(a <= b) and np.any(a < b))


def pareto_fronts(objectives: np.ndarray) -> list[list[int]]:
    """Non-dominated sorting of rows of ``objectives`` (N, m): front 0 first."""
    remaining = list(range(len(objectives)))
    fronts = []
    while remaining:
        front = [i for i in remaining if not any(dominates(objectives[j], objectives[i]) for j in remaining if j != i)]
        fronts.append(front)
        remaining = [i for i in remaining if i not in front]
    return fronts


def survivors(objectives: np.ndarray, errors: np.ndarray, count: int) -> list[int]:
    chosen = []
    for front in pareto_fronts(objectives):
        if len(chosen) + len(front) <= count:
            chosen += front
        else:
            chosen += sorted(front, key=lambda i: (errors[i], i))[: count - len(chosen)]
            break
    return chosen


@dataclass
class AFPOState:
    generation: int
    population: np.ndarray
    ages: np.ndarray
    errors: np.ndarray
    extras: np.ndarray
    tops: np.ndarray
    rngs: list
    history: list
    memo: list
    evaluations: int


class AFPO:
    name = "afpo"

    def __init__(self, config: AFPOConfig):
        self.config = config

    @property
    def new_per_generation(self) -> int:
        return self.config.population

    def _extras(self, genomes, n):
        return np.array([extra_objectives(g, self.config.objectives, n) for g in genomes]).reshape(len(genomes), -1)

    def start(self, evaluator: Evaluator) -> AFPOState:
        c, n = self.config, evaluator.spec.diameter_voxels
        rngs = trial_rngs(c.seed, c.trials, c.first_trial)
        pop = np.stack([random_genomes(r, c.population, c.fibers_per_face, n) for r in rngs])
        memo = [{} for _ in rngs]
        errors, tops, new = evaluate_new(memo, pop, evaluator, n, known=[{} for _ in rngs])
        state = AFPOState(0, pop, np.zeros(errors.shape), errors, np.stack([self._extras(p, n) for p in pop]),
                          tops, rngs, [], memo, new)
        self._record(state)
        return state

    def step(self, state: AFPOState, evaluator: Evaluator) -> AFPOState:
        c, n = self.config, evaluator.spec.diameter_voxels
        kids, kid_ages = [], []
        for t, rng in enumerate(state.rngs):
            parents = rng.integers(0, c.population, size=c.population - 1)
            children = [mutate(rng, state.population[t, p], n) for p in parents]
            children.append(random_genomes(rng, 1, c.fibers_per_face, n)[0])
            kids.append(np.stack(children))
            kid_ages.append(np.append(state.ages[t, parents] + 1, 0.0))
        errors, tops, new = evaluate_new(state.memo, kids, evaluator, n,
                                         known=known_tops(state.population, state.tops))
        for t in range(c.trials):
            pool = np.concatenate([state.population[t], kids[t]])
            ages = np.concatenate([state.ages[t] + 1, kid_ages[t]])
            errs = np.concatenate([state.errors[t], errors[t]])
            extras = np.concatenate([state.extras[t], self._extras(kids[t], n)])
            tps = np.concatenate([state.tops[t], tops[t]])
            objectives = np.column_stack([ages, errs, extras])
            keep = survivors(objectives, errs, c.population)
            state.population[t], state.ages[t], state.errors[t] = pool[keep], ages[keep], errs[keep]
            state.extras[t], state.tops[t] = extras[keep], tps[keep]
        state.generation += 1
        state.evaluations += new
        self._record(state)
        return state

    def _record(self, state):
        trials = len(state.population)
        previous = [row["best_error"] for row in state.history[-trials:]] if state.history else [np.inf] * trials
        best = np.minimum(state.errors.min(axis=1), previous)
        record_history(state.history, state.generation, best, state.errors, state.evaluations)

    def best(self, state: AFPOState) -> list[dict]:
        out = []
        for t in range(len(state.population)):
            k = int(np.argmin(state.errors[t]))
            out.append({"genome": state.population[t, k], "error": float(state.errors[t, k]), "top": state.tops[t, k]})
        return out

    def front(self, state: AFPOState) -> list[list[dict]] | None:
        """Per trial, the non-dominated designs on (error, extras), when extra objectives are on."""
        if not self.config.objectives:
            return None
        fronts = []
        for t in range(len(state.population)):
            objectives = np.column_stack([state.errors[t], state.extras[t]])
            first = sorted(set(pareto_fronts(objectives)[0]), key=lambda i: state.errors[t, i])
            seen, items = set(), []
            for i in first:
                key = state.population[t, i].tobytes()
                if key in seen:
                    continue
                seen.add(key)
                items.append({"error": float(state.errors[t, i]),
                              **{name: float(v) for name, v in zip(self.config.objectives, state.extras[t, i])},
                              **genome_to_pattern(state.population[t, i]).to_dict()})
            fronts.append(items)
        return fronts
