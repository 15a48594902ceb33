"""The optimizers by name, so that the command line and ``compare`` build them the same way."""

from __future__ import annotations

from .afpo import AFPO, AFPOConfig
from .cmaes import CMAES, CMAConfig
from .ga import GA, GAConfig


def make_method(name: str, **settings):
    """An optimizer by name, from the shared settings (fibers_per_face, population, generations, trials, seed)."""
    objectives = tuple(settings.pop("objectives", ()) or ())
    if name == "ga":
        return GA(GAConfig(**settings))
    if name == "cmaes":
        return CMAES(CMAConfig(**settings))
    if name == "afpo":
        return AFPO(AFPOConfig(objectives=objectives, **settings))
    raise ValueError(f"unknown method {name!r}; choose from ga, cmaes, afpo (ppo: fibersheet train)")
