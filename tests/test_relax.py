"""Relaxation settings change the path to the equilibrium, never the equilibrium."""

import numpy as np
import pytest

from sim import RelaxConfig, SheetSpec, simulate
from sim.fibers import FiberPattern

TINY = SheetSpec(diameter_voxels=13)
DESIGNS = [FiberPattern(top=((0, 6, 12, 6),), bottom=((6, 0, 6, 12),)), FiberPattern(top=((1, 2, 11, 10),))]


@pytest.mark.parametrize("overrides", [{"fire_backtrack": 0.5}, {"dt_max": 1.0}, {"ramp_steps": 200}])
def test_settings_reach_the_same_shape(overrides):
    tight = {"tolerance": 1e-7}
    base = simulate(DESIGNS, spec=TINY, config=RelaxConfig(**tight))
    other = simulate(DESIGNS, spec=TINY, config=RelaxConfig(**tight, **overrides))
    assert base.converged.all() and other.converged.all()
    off = np.nansum(np.abs(other.top - base.top), axis=(1, 2)) / np.nansum(np.abs(base.top), axis=(1, 2))
    assert off.max() < 0.002  # measured: under 2e-4


def test_backtrack_out_of_range_is_named():
    with pytest.raises(ValueError, match="fire_backtrack"):
        RelaxConfig(fire_backtrack=1.5)
