"""simulate(): designs in, settled heights out. A single sheet is a batch of one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .heights import heights_from_positions
from .model import SheetModel
from .solver import Relaxer
from .spec import RelaxConfig


@dataclass
class SimResult:
    """Settled shapes of a batch of B sheets on an n x n grid.

    heights: float64 (B, 3, n, n), metres: z displacement of each voxel centre from the uninflated sheet,
        after the least-squares rigid motion of all voxel centres onto the uninflated ones is removed;
        NaN outside the disc, and everywhere for a diverged sheet.
    positions: float64 (B, V, 3), metres, final voxel centres in the simulator's frame (NaN if diverged).
    materials: int8 (B, 3, n, n): 0 empty, 1 passive, 2 active, 3 fiber.
    converged, diverged: bool (B,); steps: int (B,); residual: float (B,), dimensionless (see RelaxConfig).
    """

    heights: np.ndarray
    positions: np.ndarray
    materials: np.ndarray
    converged: np.ndarray
    diverged: np.ndarray
    steps: np.ndarray
    residual: np.ndarray
    patterns: list

    @property
    def top(self) -> np.ndarray:
        """float64 (B, n, n), metres: the top layer's heights, the shape the errors compare."""
        return self.heights[:, 2]

    def __len__(self) -> int:
        return len(self.patterns)


class SimulationDiverged(RuntimeError):
    """Raised by ``simulate(..., check=True)`` when a sheet diverged or did not settle."""


def simulate(designs, *, spec=None, config: RelaxConfig = RelaxConfig(), device: str = "cpu",
             progress=None, check: bool = False) -> SimResult:
    """Inflate every design in one batch and return the settled shapes.

    designs: a FiberPattern, a dict in the fiber JSON form, a named pattern, or a list of them.
    spec: one SheetSpec for all sheets, or a list with one per sheet (same grid).
    progress: optional callable(steps_done, sheets_done). check: raise if any sheet fails to settle.
    """
    model = SheetModel.build(designs, spec, device=device)
    out = Relaxer(model, config).run(progress)
    heights = heights_from_positions(model.grid, out.positions, model.voxel_size_m)
    result = SimResult(heights=heights, positions=out.positions, materials=model.materials,
                       converged=out.converged, diverged=out.diverged, steps=out.steps, residual=out.residual,
                       patterns=model.patterns)
    if check and not result.converged.all():
        bad = np.flatnonzero(~result.converged)
        kinds = ["diverged" if result.diverged[k] else f"not settled after {result.steps[k]} steps" for k in bad]
        raise SimulationDiverged("; ".join(f"sheet {k}: {w}" for k, w in zip(bad, kinds)))
    return result
