"""simulate(): designs in, settled heights out. A single sheet is a batch of one."""

from __future__ import annotations

from contextlib import contextmanager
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


@contextmanager
def _no_bar(total_steps, sheets):
    yield None


def _progress_callback(progress):
    """A context manager factory (total_steps, sheets) -> the callback ``relax`` calls, from ``progress``."""
    if progress is None or progress is False:
        return _no_bar
    if progress is True:
        @contextmanager
        def bar(total_steps, sheets):
            from tqdm import tqdm

            with tqdm(total=total_steps, desc=f"simulating {sheets} sheet(s)", unit="step") as pbar:
                def report(steps, done):
                    pbar.update(min(steps, total_steps) - pbar.n)
                    pbar.set_postfix(settled=f"{done}/{sheets}")
                yield report
        return bar
    if callable(progress):
        @contextmanager
        def given(total_steps, sheets):
            yield progress
        return given
    raise ValueError(f"progress must be None, True, False or a callable(steps_done, sheets_done), got {progress!r}")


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
    progress: None or False (quiet), True (a progress bar on stderr), or a callable(steps_done, sheets_done).
    check: raise if any sheet fails to settle.
    """
    designs = design_list(designs)
    specs = batch_specs(spec, len(designs))
    callback = _progress_callback(progress)
    plan = plan_shards(len(designs), resolve_devices(device), shards)
    models = [SheetModel.build([designs[i] for i in idx], [specs[i] for i in idx], device=dev) for dev, idx in plan]
    with callback(config.max_steps, len(designs)) as report:
        outs = relax([Relaxer(m, config) for m in models], report)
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
