"""fibersheet's simulator: a batched Warp voxel-beam model of a fiber-constrained pneumatic bilayer."""

import logging as _logging

import warp as _wp

# Warp's start-up banner is noise on a command line; warnings and errors still show.
_wp.config.log_level = _logging.WARNING

from .devices import init_warp as _init_warp

# Start Warp now, before anything else does, so that a machine without a GPU hears nothing of CUDA
# unless a CUDA device is asked for.
_init_warp()

from .fibers import DesignError, FiberPattern, bresenham, hand_saddle, load_designs
from .grid import disc_mask, make_grid, marker_blocks
from .model import SheetModel, material_map
from .simulate import SimResult, SimulationDiverged, simulate
from .solver import Relaxer
from .spec import RelaxConfig, SheetSpec

__all__ = [
    "DesignError", "FiberPattern", "RelaxConfig", "Relaxer", "SheetModel", "SheetSpec", "SimResult",
    "SimulationDiverged", "bresenham", "disc_mask", "hand_saddle", "load_designs", "make_grid", "marker_blocks",
    "material_map", "simulate",
]
