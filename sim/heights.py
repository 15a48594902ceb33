"""From voxel positions to heights: rigid-body motion removed, z displacement on the grid."""

from __future__ import annotations

import numpy as np


def rigid_align(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Least-squares rotation plus translation (Kabsch, no scaling) of points (B, V, 3) onto reference (V, 3).

    This removes whatever rigid motion a free-floating sheet picked up; rows with NaN stay NaN.
    """
    points = np.asarray(points, dtype=np.float64)
    ref_c = reference.mean(axis=0)
    pc = points.mean(axis=1, keepdims=True)
    h = np.einsum("bvi,vj->bij", points - pc, reference - ref_c)
    bad = ~np.isfinite(h).all(axis=(1, 2))
    h[bad] = np.eye(3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", u, vt)))
    fix = np.ones((len(points), 3))
    fix[:, 2] = d
    rot = np.einsum("bij,bj,bjk->bik", u, fix, vt)  # maps centred points onto the reference frame
    out = np.einsum("bvi,bij->bvj", points - pc, rot) + ref_c
    out[bad] = np.nan
    return out


def heights_from_positions(grid, positions: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """float64 (B, 3, n, n), metres: aligned z minus uninflated z of every voxel centre, NaN outside the disc."""
    rest = grid.rest_positions(voxel_size_m)
    aligned = rigid_align(positions, rest)
    return grid.to_grid(aligned[..., 2] - rest[None, :, 2])
