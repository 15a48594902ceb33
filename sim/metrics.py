"""The paper's error measures (Eq. 1-3). Heights are metres; NaN marks voxels outside the disc."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import directed_hausdorff

from .grid import marker_blocks


def _baseline(u, like):
    return np.zeros_like(like) if u is None else np.broadcast_to(np.asarray(u, dtype=np.float64), like.shape)


ALIGNMENTS = (None, "plane")


def plane_basis(n: int, inside: np.ndarray) -> np.ndarray:
    """(m, 3): the columns 1, x, y at the m voxels ``inside`` (x, y in voxels from the disc centre)."""
    c = (n - 1) / 2.0
    i, j = np.nonzero(inside)
    return np.stack([np.ones(len(i)), i - c, j - c], axis=1)


def remove_plane(values: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """values (..., m) less their least-squares plane a + b x + c y (basis from ``plane_basis``)."""
    coef = values @ np.linalg.pinv(basis).T  # (..., 3)
    return values - coef @ basis.T


def simulation_error(s, t, u=None, align: str | None = None) -> np.ndarray | float:
    """Eq. 1: sum |s - t| / sum |t - u| over the disc voxels.

    s: simulated heights (n, n) or a batch (B, n, n); t: target heights (n, n); u: uninflated baseline
    (n, n), zero by default since heights are displacements from the uninflated sheet. Voxels where the
    target is NaN (outside the disc) are left out. Returns a float, or (B,) for a batch.

    align: None for the paper's literal Eq. 1, which the paper's own targets (the saddle and the monkey
    saddle, made on the simulator's frame) are scored by. "plane" for a user's target (a function, a
    height map, a scan), whose zero and tilt are arbitrary: the least-squares plane a + b x + c y of
    s - t is removed before the sum, and the denominator uses t - u less its own least-squares plane, so
    the error is the same whatever plane is added to the target or to the sheet.
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"simulation_error: align must be None (the paper's Eq. 1) or 'plane', got {align!r}")
    s = np.asarray(s, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 2 or s.shape[-2:] != t.shape:
        raise ValueError(f"simulation_error: shapes differ: simulated {s.shape}, target {t.shape}")
    inside = np.isfinite(t)
    relief = (t - _baseline(u, t))[inside]
    diff = (s - t)[..., inside]
    if align == "plane":
        raw = np.abs(relief).sum()
        basis = plane_basis(t.shape[0], inside)
        relief, diff = remove_plane(relief, basis), remove_plane(diff, basis)
        # What is left of a plane is rounding, not relief.
        if not np.abs(relief).sum() > 1e-9 * raw:
            raise ValueError("simulation_error: the target is a plane; nothing is left to score once its offset "
                             "and tilt are removed")
    denom = np.abs(relief).sum()
    if not denom > 0:
        raise ValueError("simulation_error: the target does not differ from the baseline (zero denominator)")
    err = np.abs(diff).sum(axis=-1) / denom
    return float(err) if np.ndim(err) == 0 else err


def marker_heights(h, markers=None) -> np.ndarray:
    """(..., 20): the mean height of each marker's 4 voxels; h is (..., n, n)."""
    h = np.asarray(h, dtype=np.float64)
    blocks = marker_blocks(h.shape[-1]) if markers is None else np.asarray(markers)
    return h[..., blocks[..., 0], blocks[..., 1]].mean(axis=-1)


def transfer_error(s, r, u=None, markers=None) -> float:
    """Eq. 2: sum_j |s_j - r_j| / sum_j |r_j - u_j| over the 20 markers.

    s: simulated top heights (n, n); r: measured marker heights (20,), metres from the uninflated sheet's
    plane; u: uninflated baseline heights (n, n), zero by default; markers: (20, 4, 2) voxel blocks,
    by default ``sim.grid.marker_blocks``. s_j and u_j are the means over each marker's four voxels.
    """
    blocks = marker_blocks(np.shape(s)[-1]) if markers is None else np.asarray(markers)
    r = np.asarray(r, dtype=np.float64)
    if r.shape != (len(blocks),):
        raise ValueError(f"transfer_error: need {len(blocks)} measured marker heights, got shape {r.shape}")
    sj = marker_heights(s, blocks)
    uj = np.zeros_like(r) if u is None else marker_heights(u, blocks)
    if not (np.isfinite(sj).all() and np.isfinite(r).all()):
        raise ValueError("transfer_error: non-finite marker heights")
    denom = np.abs(r - uj).sum()
    if not denom > 0:
        raise ValueError("transfer_error: the measured heights do not differ from the baseline")
    return float(np.abs(sj - r).sum() / denom)


def hausdorff_distance(a, b) -> float:
    """Eq. 3: max(h(A, B), h(B, A)) between two boolean fiber masks (n, n), in voxels."""
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"hausdorff_distance: need two masks of the same 2-D shape, got {a.shape} and {b.shape}")
    pa, pb = np.argwhere(a.astype(bool)), np.argwhere(b.astype(bool))
    if len(pa) == 0 or len(pb) == 0:
        raise ValueError("hausdorff_distance: a mask is empty (no fiber voxel)")
    return float(max(directed_hausdorff(pa, pb)[0], directed_hausdorff(pb, pa)[0]))
