"""SheetModel: the static description of a batch of sheets (topology, materials, masses), built once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import kernels
from .fibers import FiberPattern, design_list, resolve
from .grid import BOTTOM, MIDDLE, TOP, Grid, make_grid
from .spec import SheetSpec, batch_specs

# Material codes, as in the Voxelyze reference's *_material.npy maps.
EMPTY, PASSIVE, ACTIVE, FIBER = 0, 1, 2, 3

# Gershgorin bounds on one beam's stiffness rows, per unit E L (translation) and E L^3 (rotation, per rad):
# with these masses no voxel's own stiffness-to-mass ratio exceeds 1, so dt = 2 is the stability limit.
TRANSLATION_ROW = 4.0
ROTATION_ROW = 3.0


def material_map(pattern: FiberPattern, n: int) -> np.ndarray:
    """int8 (3, n, n): 0 empty, 1 passive, 2 active (middle), 3 fiber."""
    grid = make_grid(n)
    out = np.zeros((3, n, n), dtype=np.int8)
    out[:, grid.mask] = PASSIVE
    out[MIDDLE, grid.mask] = ACTIVE
    out[TOP][pattern.mask("top", n)] = FIBER
    out[BOTTOM][pattern.mask("bottom", n)] = FIBER
    return out


@dataclass
class SheetModel:
    """A batch of B sheets on one grid. Sheets may differ in fibers and in their own material numbers.

    Device arrays (B = sheets, V = voxels):
        voxel_nbr: int32 (V, 6), the grid's neighbour table (see Grid).
        modulus: float32 (B, V), Pa, each voxel's Young's modulus; a bond takes the series modulus of its ends.
        growth: float32 (B, V), the fractional size growth of each voxel when fully inflated.
        mass: float32 (B, V), N/m; inertia: float32 (B, V), N m/rad. Stiffness-scaled (see RelaxConfig).
    """

    grid: Grid
    specs: list[SheetSpec]
    patterns: list[FiberPattern]
    materials: np.ndarray
    device: str
    voxel_size_m: float
    voxel_nbr: wp.array
    modulus: wp.array
    growth: wp.array
    mass: wp.array
    inertia: wp.array

    @property
    def batch(self) -> int:
        return len(self.patterns)

    @classmethod
    def build(cls, patterns, specs=None, device: str = "cpu") -> SheetModel:
        """Build the model for ``patterns`` (one FiberPattern/dict/name or a list), one spec or one per sheet."""
        patterns = design_list(patterns)
        specs = batch_specs(specs, len(patterns))
        first = specs[0]
        n = first.diameter_voxels
        grid = make_grid(n)
        patterns = [resolve(p, n) for p in patterns]
        materials = np.stack([material_map(p, n) for p in patterns])

        layer, i, j = grid.cells.T
        codes = materials[:, layer, i, j]  # (B, V)
        table = np.array([[0.0, s.passive_modulus_pa, s.active_modulus_pa, s.fiber_modulus_pa] for s in specs])
        modulus = np.take_along_axis(table, codes.astype(np.int64), axis=1)  # (B, V)
        growth = np.where(codes == ACTIVE, np.array([s.active_growth for s in specs])[:, None], 0.0)

        def f32(a):
            return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=float, device=device)

        def i32(a):
            return wp.array(np.ascontiguousarray(a, dtype=np.int32), dtype=wp.int32, device=device)

        B, V = len(patterns), grid.voxel_count
        nbr, modulus = i32(grid.voxel_nbr), f32(modulus)
        mass = wp.empty((B, V), dtype=float, device=device)
        inertia = wp.empty((B, V), dtype=float, device=device)
        size = first.voxel_size_m
        wp.launch(kernels.voxel_masses, dim=(B, V), device=device, inputs=[
            nbr, modulus, TRANSLATION_ROW * size, ROTATION_ROW * size**3], outputs=[mass, inertia])
        return cls(
            grid=grid, specs=specs, patterns=patterns, materials=materials, device=device, voxel_size_m=size,
            voxel_nbr=nbr, modulus=modulus, growth=f32(growth), mass=mass, inertia=inertia,
        )
