"""The optimizers by name, so that the command line and ``compare`` build them the same way."""

from __future__ import annotations

from .afpo import AFPO, AFPOConfig
from .cmaes import CMAES, CMAConfig
from .ga import GA, GAConfig
from .memetic import Memetic, MemeticConfig

# The memetic search started from a mask net (evolve --masks, compare's memetic-masks): its restarts are led by
# the net's further decodes, and each start, the first or a restart, gets the whole patience on its own best,
# so that a restart near the answer is worked on rather than cut when it does not soon beat the first start
# (bench/NOTES.md, "Restarts from the net's decodes").
MASKS_SEARCH = {"patience_on": "restart"}


def paper_fibers(target: str) -> int:
    """Fibers a face the paper gives a target: 7 for its monkey saddle, 5 for every other."""
    return 7 if target == "monkey_saddle" else 5


def generations_for(name: str, population: int, budget: int) -> int:
    """Generations that spend at most ``budget`` sheets a trial at ``population`` a generation: the first
    generation simulates the population, each later one its new sheets (the GA keeps its best: one fewer)."""
    # A population too small to run is the optimizer's config to refuse, with its own message.
    per_generation = max(1, population - 1 if name == "ga" else population)
    return 1 + max(0, (budget - population) // per_generation)


def population_for(budget: int) -> int:
    """The memetic search's sheets a generation for a run of ``budget`` sheets a trial, when none is asked for:
    a thirtieth of the budget, 16 to 48 (8 under 240 sheets). Short runs gain from more, smaller generations,
    long ones from the default's 48 (bench/NOTES.md, "A run's generation size")."""
    return int(min(48, max(8 if budget < 240 else 16, budget // 30)))


def make_method(name: str, **settings):
    """An optimizer by name, from the shared settings (fibers_per_face, population, generations, trials, seed)."""
    objectives = tuple(settings.pop("objectives", ()) or ())
    if name == "memetic":
        return Memetic(MemeticConfig(**settings))
    if name == "ngopt":  # nevergrad is an optional extra: imported only when asked for
        from .ngopt import NGConfig, NGOpt

        return NGOpt(NGConfig(**settings))
    if name == "ga":
        return GA(GAConfig(**settings))
    if name == "cmaes":
        return CMAES(CMAConfig(**settings))
    if name == "afpo":
        return AFPO(AFPOConfig(objectives=objectives, **settings))
    raise ValueError(f"unknown method {name!r}; choose from memetic, ga, cmaes, afpo, ngopt (ppo: fibersheet train)")
