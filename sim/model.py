"""SheetModel: the static description of a batch of sheets (topology, materials, masses), built once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .fibers import FiberPattern, resolve
from .grid import BOTTOM, MIDDLE, TOP, Grid, make_grid
from .spec import SheetSpec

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


def series_modulus(e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Voxelyze's modulus of a bond between two materials: 2 E1 E2 / (E1 + E2) (springs in series)."""
    return 2.0 * e1 * e2 / (e1 + e2)


@dataclass
class SheetModel:
    """A batch of B sheets on one grid. Sheets may differ in fibers and in their own material numbers.

    Device arrays (B = sheets, V = voxels, nb = bonds):
        bond_modulus: float32 (B, nb), Pa.
        growth: float32 (B, V), the fractional size growth of each voxel when fully inflated.
        mass: float32 (B, V), N/m; inertia: float32 (B, V), N m/rad. Stiffness-scaled (see RelaxConfig).
    """

    grid: Grid
    specs: list[SheetSpec]
    patterns: list[FiberPattern]
    materials: np.ndarray
    device: str
    voxel_size_m: float
    bond_neg: wp.array
    bond_pos: wp.array
    bond_axis: wp.array
    voxel_bond: wp.array
    voxel_side: wp.array
    bond_modulus: wp.array
    growth: wp.array
    mass: wp.array
    inertia: wp.array

    @property
    def batch(self) -> int:
        return len(self.patterns)

    @classmethod
    def build(cls, patterns, specs=None, device: str = "cpu") -> "SheetModel":
        """Build the model for ``patterns`` (one FiberPattern/dict/name or a list), one spec or one per sheet."""
        if isinstance(patterns, (FiberPattern, dict, str)):
            patterns = [patterns]
        patterns = list(patterns)
        if not patterns:
            raise ValueError("need at least one design to simulate")
        if specs is None:
            specs = SheetSpec()
        if isinstance(specs, SheetSpec):
            specs = [specs] * len(patterns)
        specs = list(specs)
        if len(specs) != len(patterns):
            raise ValueError(f"got {len(specs)} sheet specs for {len(patterns)} designs")
        first = specs[0]
        for k, s in enumerate(specs):
            if not s.same_grid(first):
                raise ValueError(f"sheet {k}: every sheet of a batch needs the same diameter_voxels and voxel_size_m")
        n = first.diameter_voxels
        grid = make_grid(n)
        patterns = [resolve(p, n) for p in patterns]
        materials = np.stack([material_map(p, n) for p in patterns])

        layer, i, j = grid.cells.T
        codes = materials[:, layer, i, j]  # (B, V)
        table = np.array([[0.0, s.passive_modulus_pa, s.active_modulus_pa, s.fiber_modulus_pa] for s in specs])
        modulus = np.take_along_axis(table, codes.astype(np.int64), axis=1)  # (B, V)
        growth = np.where(codes == ACTIVE, np.array([s.active_growth for s in specs])[:, None], 0.0)
        bond_e = series_modulus(modulus[:, grid.bond_neg], modulus[:, grid.bond_pos])

        size = first.voxel_size_m
        mass = np.zeros_like(modulus)
        for ends in (grid.bond_neg, grid.bond_pos):
            np.add.at(mass, (slice(None), ends), bond_e)
        inertia = mass * (ROTATION_ROW * size**3)
        mass = mass * (TRANSLATION_ROW * size)

        def f32(a):
            return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=float, device=device)

        def i32(a):
            return wp.array(np.ascontiguousarray(a, dtype=np.int32), dtype=wp.int32, device=device)

        return cls(
            grid=grid, specs=specs, patterns=patterns, materials=materials, device=device, voxel_size_m=size,
            bond_neg=i32(grid.bond_neg), bond_pos=i32(grid.bond_pos), bond_axis=i32(grid.bond_axis),
            voxel_bond=i32(grid.voxel_bond), voxel_side=i32(grid.voxel_side),
            bond_modulus=f32(bond_e), growth=f32(growth), mass=f32(mass), inertia=f32(inertia),
        )
