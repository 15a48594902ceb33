"""Relaxation settings change the path to the equilibrium, never the equilibrium; the settle test waits for rest."""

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


# A random 25-voxel design whose forces fall under the tolerance while it still creeps along a soft mode.
CREEPER = FiberPattern(top=((19, 1, 19, 7), (8, 14, 24, 1), (12, 5, 22, 11), (21, 22, 2, 19), (19, 20, 24, 19)),
                       bottom=((20, 17, 7, 21), (17, 17, 24, 18), (8, 7, 8, 4), (2, 18, 19, 4), (9, 22, 20, 14)))


def test_a_sheet_still_moving_is_not_settled():
    """The default test waits for rest; the force test alone stopped this sheet 3 % short of its equilibrium."""
    spec = SheetSpec(diameter_voxels=25)
    equilibrium = simulate(CREEPER, spec=spec, config=RelaxConfig(tolerance=1e-12, max_steps=6000)).top
    scale = np.nansum(np.abs(equilibrium))
    settled = simulate(CREEPER, spec=spec)
    force_only = simulate(CREEPER, spec=spec, config=RelaxConfig(motion_weight=0.0, settle_steps=1))
    assert settled.converged.all() and force_only.converged.all()
    assert np.nansum(np.abs(settled.top - equilibrium)) / scale < 0.005  # measured: 0.03 %
    assert np.nansum(np.abs(force_only.top - equilibrium)) / scale > 0.02  # measured: 3.1 %


@pytest.mark.parametrize("overrides, name", [({"settle_steps": 0}, "settle_steps"),
                                             ({"motion_weight": -1.0}, "motion_weight"),
                                             ({"motion_weight": float("nan")}, "motion_weight")])
def test_bad_settle_settings_are_named(overrides, name):
    with pytest.raises(ValueError, match=name):
        RelaxConfig(**overrides)
