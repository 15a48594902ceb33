"""From voxel positions to heights: rigid-body motion removed, z displacement on the grid."""

from __future__ import annotations

import numpy as np


def rigid_transform(points: np.ndarray, reference: np.ndarray):
    """Least-squares rotation plus translation (Kabsch, no scaling) of points (B, V, 3) onto reference (V, 3).

    Returns (centred points (B, V, 3), rotation (B, 3, 3) acting on the right, reference centroid (3,),
    bad (B,) for sheets with non-finite points): the aligned points are ``centred @ rotation + centroid``.
    """
    points = np.asarray(points, dtype=np.float64)
    ref_c = reference.mean(axis=0)
    centred = points - points.mean(axis=1, keepdims=True)
    h = np.matmul(centred.transpose(0, 2, 1), reference - ref_c)
    bad = ~np.isfinite(h).all(axis=(1, 2))
    h[bad] = np.eye(3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.matmul(u, vt)))
    u[:, :, 2] *= d[:, None]
    return centred, np.matmul(u, vt), ref_c, bad


def rigid_align(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """points (B, V, 3) moved rigidly onto reference (V, 3) in the least-squares sense; rows with NaN stay NaN.

    This removes whatever rigid motion a free-floating sheet picked up.
    """
    centred, rot, ref_c, bad = rigid_transform(points, reference)
    out = np.matmul(centred, rot) + ref_c
    out[bad] = np.nan
    return out


def heights_from_positions(grid, positions: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """float64 (B, 3, n, n), metres: aligned z minus uninflated z of every voxel centre, NaN outside the disc."""
    rest = grid.rest_positions(voxel_size_m)
    centred, rot, ref_c, bad = rigid_transform(positions, rest)
    z = np.matmul(centred, rot[:, :, 2:])[..., 0] + (ref_c[2] - rest[None, :, 2])
    z[bad] = np.nan
    return grid.to_grid(z)
