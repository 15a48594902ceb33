"""Geometry of the voxel disc: which voxels exist, how they are numbered and bonded, where the markers sit.

Arrays over the grid are indexed ``[layer, i, j]``: i runs along x, j along y; layer 0 is the bottom face,
1 the middle (expanding) layer, 2 the top face. Voxels are numbered layer by layer, then i, then j.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

LAYERS = 3
BOTTOM, MIDDLE, TOP = 0, 1, 2
FACE_LAYER = {"bottom": BOTTOM, "top": TOP}

# Bond direction slots of a voxel: neighbour along -x, +x, -y, +y, -z, +z.
SLOTS = 6


def disc_mask(n: int) -> np.ndarray:
    """bool (n, n): voxel (i, j) is in the disc iff (i - c)^2 + (j - c)^2 < (n/2)^2, c = (n - 1)/2."""
    return _disc_mask(n).copy()


@lru_cache(maxsize=16)
def _disc_mask(n: int) -> np.ndarray:
    c = (n - 1) / 2.0
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return (i - c) ** 2 + (j - c) ** 2 < (n / 2.0) ** 2


@dataclass(frozen=True)
class Grid:
    """Topology of the three-layer disc, shared by every sheet of a batch.

    Attributes:
        n: voxels across the disc.
        mask: bool (n, n), the disc footprint.
        index: int32 (3, n, n), voxel number or -1 outside the disc.
        cells: int32 (V, 3), the (layer, i, j) of each voxel.
        bond_neg, bond_pos: int32 (nb,), the voxels at the low and high end of each bond.
        bond_axis: int32 (nb,), 0 = x, 1 = y, 2 = z.
        voxel_nbr: int32 (V, 6), the neighbour in each direction slot (-x, +x, -y, +y, -z, +z) or -1. In an odd
            slot the voxel is the low end of the bond, in an even slot its high end.
    """

    n: int
    mask: np.ndarray
    index: np.ndarray
    cells: np.ndarray
    bond_neg: np.ndarray
    bond_pos: np.ndarray
    bond_axis: np.ndarray
    voxel_nbr: np.ndarray

    @property
    def voxel_count(self) -> int:
        return len(self.cells)

    @property
    def bond_count(self) -> int:
        return len(self.bond_neg)

    def rest_positions(self, voxel_size_m: float) -> np.ndarray:
        """float64 (V, 3), metres: uninflated voxel centres, the disc centred on the origin, middle layer at z = 0."""
        c = (self.n - 1) / 2.0
        layer, i, j = self.cells.T.astype(np.float64)
        return np.stack([(i - c), (j - c), (layer - MIDDLE)], axis=1) * voxel_size_m

    def to_grid(self, values: np.ndarray, fill=np.nan) -> np.ndarray:
        """Scatter per-voxel values (..., V) onto (..., 3, n, n), ``fill`` outside the disc."""
        values = np.asarray(values)
        out = np.full(values.shape[:-1] + (LAYERS, self.n, self.n), fill, dtype=np.result_type(values, type(fill)))
        layer, i, j = self.cells.T
        out[..., layer, i, j] = values
        return out


@lru_cache(maxsize=16)
def make_grid(n: int) -> Grid:
    mask = disc_mask(n)
    index = np.full((LAYERS, n, n), -1, dtype=np.int32)
    cells = np.array([(layer, i, j) for layer in range(LAYERS) for i in range(n) for j in range(n) if mask[i, j]],
                     dtype=np.int32)
    index[cells[:, 0], cells[:, 1], cells[:, 2]] = np.arange(len(cells), dtype=np.int32)

    neg, pos, axis = [], [], []
    steps = ((0, 1, 0), (0, 0, 1), (1, 0, 0))  # (dlayer, di, dj) for axes x, y, z
    for v, (layer, i, j) in enumerate(cells):
        for a, (dl, di, dj) in enumerate(steps):
            l2, i2, j2 = layer + dl, i + di, j + dj
            if l2 < LAYERS and i2 < n and j2 < n and index[l2, i2, j2] >= 0:
                neg.append(v)
                pos.append(index[l2, i2, j2])
                axis.append(a)
    bond_neg = np.array(neg, dtype=np.int32)
    bond_pos = np.array(pos, dtype=np.int32)
    bond_axis = np.array(axis, dtype=np.int32)

    voxel_nbr = np.full((len(cells), SLOTS), -1, dtype=np.int32)
    voxel_nbr[bond_neg, 2 * bond_axis + 1] = bond_pos
    voxel_nbr[bond_pos, 2 * bond_axis] = bond_neg
    for arr in (mask, index, cells, bond_neg, bond_pos, bond_axis, voxel_nbr):
        arr.setflags(write=False)
    return Grid(n, mask, index, cells, bond_neg, bond_pos, bond_axis, voxel_nbr)


def marker_blocks(n: int) -> np.ndarray:
    """int (20, 4, 2): the default layout of the 20 fiducial markers, each a 2x2 block of top-face voxels.

    One marker at the centre, 6 on a ring at 0.32 of the radius and 13 on a ring at 0.70 of the radius,
    so the markers cover the disc about evenly (as the 20 painted dots of the paper's Fig. 2d). Entry
    [m, k] is the (i, j) of the k-th voxel of marker m; a block's lower corner is the voxel nearest to
    half a voxel below the marker's centre, so a block is centred on its point to within half a voxel.
    """
    c = (n - 1) / 2.0
    radius = n / 2.0
    points = [(c, c)]
    for count, frac, phase in ((6, 0.32, 0.0), (13, 0.70, np.pi / 13)):
        for k in range(count):
            angle = phase + 2 * np.pi * k / count
            points.append((c + frac * radius * np.cos(angle), c + frac * radius * np.sin(angle)))
    mask = disc_mask(n)
    blocks = np.zeros((len(points), 4, 2), dtype=np.int64)
    for m, (x, y) in enumerate(points):
        i0 = int(np.clip(np.round(x - 0.5), 0, n - 2))
        j0 = int(np.clip(np.round(y - 0.5), 0, n - 2))
        block = [(i0, j0), (i0 + 1, j0), (i0, j0 + 1), (i0 + 1, j0 + 1)]
        if not all(mask[i, j] for i, j in block):
            raise ValueError(f"marker {m} does not fit inside a disc of {n} voxels")
        blocks[m] = block
    return blocks


def marker_centres_m(n: int, voxel_size_m: float) -> np.ndarray:
    """float (20, 2), metres: each marker's centre in the sheet's plane, origin at the disc centre."""
    c = (n - 1) / 2.0
    return (marker_blocks(n).mean(axis=1) - c) * voxel_size_m


def clip_to_disc(p, q, radius):
    """The part of segment p-q (2-vectors) inside the circle of ``radius`` about the origin, or None.

    The template (in mm) and the figures (in voxels) both draw a fiber only where it lies on the sheet."""
    d = q - p
    a, b, c = d @ d, 2 * p @ d, p @ p - radius**2
    if a == 0:
        return (p, q) if c <= 0 else None
    disc = b * b - 4 * a * c
    if disc <= 0:
        return None
    t0, t1 = (-b - np.sqrt(disc)) / (2 * a), (-b + np.sqrt(disc)) / (2 * a)
    t0, t1 = max(t0, 0.0), min(t1, 1.0)
    return (p + t0 * d, p + t1 * d) if t1 > t0 else None


def fiber_extent(fiber, n: int):
    """Where fiber (x0, y0, x1, y1) lies on the disc, in grid units (voxel (i, j)'s centre at (i, j)): a fiber
    covers its end voxels whole, so it runs half a voxel past each end voxel's centre, clipped to the disc's
    edge (radius n/2 about the centre). Returns (start, end) 2-vectors, or None where it misses the disc."""
    c = (n - 1) / 2.0
    p = np.array(fiber[:2], float) - c
    q = np.array(fiber[2:], float) - c
    d = q - p
    d = d / np.linalg.norm(d) if d.any() else np.array([1.0, 0.0])
    clipped = clip_to_disc(p - 0.5 * d, q + 0.5 * d, n / 2.0)
    return None if clipped is None else (clipped[0] + c, clipped[1] + c)
