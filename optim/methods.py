"""The optimizers by name, so that the command line and ``compare`` build them the same way."""

from __future__ import annotations

from .afpo import AFPO, AFPOConfig
from .cmaes import CMAES, CMAConfig
from .ga import GA, GAConfig
from .memetic import Memetic, MemeticConfig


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
