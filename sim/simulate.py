"""simulate(): designs in, settled heights out. A single sheet is a batch of one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .devices import plan_shards, resolve_devices
from .fibers import design_list
from .heights import heights_from_positions
from .model import SheetModel
from .solver import Relaxer, relax
from .spec import RelaxConfig, batch_specs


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
             shards: int | None = None, progress=None, check: bool = False) -> SimResult:
    """Inflate every design in one batch and return the settled shapes.

    designs: a FiberPattern, a dict in the fiber JSON form, a named pattern, or a list of them.
    spec: one SheetSpec for all sheets, or a list with one per sheet (same grid).
    device: "cpu", "cuda", "cuda:1", a comma-separated list such as "cuda:0,cuda:1", or "cuda:all".
    shards: how many pieces the batch is cut into, dealt over the devices (default: one per GPU, or one
        per CPU core). Every sheet settles exactly as it would alone, so the split never changes a result.
    progress: optional callable(steps_done, sheets_done). check: raise if any sheet fails to settle.
    """
    designs = design_list(designs)
    specs = batch_specs(spec, len(designs))
    plan = plan_shards(len(designs), resolve_devices(device), shards)
    models = [SheetModel.build([designs[i] for i in idx], [specs[i] for i in idx], device=dev) for dev, idx in plan]
    outs = relax([Relaxer(m, config) for m in models], progress)
    join = lambda name: np.concatenate([getattr(o, name) for o in outs])  # noqa: E731
    grid, size = models[0].grid, models[0].voxel_size_m
    positions = join("positions")
    result = SimResult(heights=heights_from_positions(grid, positions, size), positions=positions,
                       materials=np.concatenate([m.materials for m in models]), converged=join("converged"),
                       diverged=join("diverged"), steps=join("steps"), residual=join("residual"),
                       patterns=[p for m in models for p in m.patterns])
    if check and not result.converged.all():
        bad = np.flatnonzero(~result.converged)
        kinds = ["diverged" if result.diverged[k] else f"not settled after {result.steps[k]} steps" for k in bad]
        raise SimulationDiverged("; ".join(f"sheet {k}: {w}" for k, w in zip(bad, kinds)))
    return result
