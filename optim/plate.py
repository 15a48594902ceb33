"""A physical surrogate of the settled shape: a linear plate bent by the curvature its fibers' bonds ask for.

A fiber bond on the top face keeps the top from stretching along the bond, so the inflated sheet curls up
along it there; a bottom bond curls it down. A plate whose rest curvature is that field settles, in the
linear theory, to the heights h that minimise the bending energy sum over the disc of
(h_xx - k_xx)^2 + (h_yy - k_yy)^2 + 2 h_xy^2 (no Poisson coupling). That map from the bonds to the heights
is linear and fixed by the grid alone, so it is built once per sheet size; only its scale, one number per
face (metres of height per unit of bond curvature), depends on the materials, the pressure and how the big
deflections stiffen the sheet, and it is fitted to the sheets a search has simulated.

Unlike a surrogate learned from the sheets alone (``surrogate.ShapeModel``) it needs two numbers, not
thousands, so it ranks candidates well from a search's first generation on. It ignores what the linear
theory leaves out: stretching (two crossed fibers) and the rim. The shear lag that makes a short straight run
of a fiber weak is in the features already (``surrogate.run_weights``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane

from .surrogate import CELLS, columns

FIT_SHEETS = 128  # the latest sheets the scales are fitted to


def _second_differences(n: int):
    """Sparse (rows, q) operators on the disc's q voxels: h_00 and h_11 at voxels whose two neighbours
    along the axis are on the disc, and h_01 where the four diagonal neighbours are; with the voxels each
    row belongs to."""
    disc = disc_mask(n)
    index = -np.ones((n, n), np.int64)
    ii, jj = np.nonzero(disc)
    index[ii, jj] = np.arange(len(ii))
    stencils = (
        [((1, 0), 1.0), ((0, 0), -2.0), ((-1, 0), 1.0)],
        [((0, 1), 1.0), ((0, 0), -2.0), ((0, -1), 1.0)],
        [((1, 1), 0.25), ((1, -1), -0.25), ((-1, 1), -0.25), ((-1, -1), 0.25)],
    )
    out = []
    for stencil in stencils:
        rows, cols, vals, at = [], [], [], []
        for a, (i, j) in enumerate(zip(ii, jj)):
            cells = [(i + di, j + dj) for (di, dj), _ in stencil]
            if all(0 <= p < n and 0 <= r < n and disc[p, r] for p, r in cells):
                for (p, r), (_, w) in zip(cells, stencil):
                    rows.append(len(at))
                    cols.append(index[p, r])
                    vals.append(w)
                at.append(a)
        out.append((sparse.csr_matrix((vals, (rows, cols)), shape=(len(at), len(ii))), np.array(at, np.int64)))
    return out, len(ii)


@lru_cache(maxsize=4)
def bend_basis(n: int) -> np.ndarray:
    """float64 (2, c * c, q): the plane-free heights (at the disc's q voxels) that a unit rest curvature
    along axis 0 (first) or axis 1 over each pooled feature cell gives, on the n-voxel sheet. The cells are
    those of ``surrogate.pooled_bonds``: c = ceil(n / f) per side with f = ceil(n / CELLS) voxels each."""
    ops, q = _second_differences(n)
    (d0, at0), (d1, at1), (d2, _) = ops
    # Rigid tilts and offsets bend nothing; the tiny ridge picks one solution and the plane goes anyway.
    energy = (d0.T @ d0 + d1.T @ d1 + 2 * d2.T @ d2 + 1e-12 * sparse.eye(q)).tocsc()
    solve = splu(energy)
    f = -(-n // CELLS)
    c = -(-n // f)
    ii, jj = np.nonzero(disc_mask(n))
    cell = (ii // f) * c + jj // f  # each disc voxel's pooled cell
    basis = np.zeros((2, c * c, q))
    for axis, (d, at) in enumerate(((d0, at0), (d1, at1))):
        spread = sparse.csr_matrix((np.ones(len(at)), (np.arange(len(at)), cell[at])), shape=(len(at), c * c))
        heights = solve.solve(np.asarray((d.T @ spread).todense()))  # (q, c * c)
        basis[axis] = remove_plane(heights.T, plane_basis(n, disc_mask(n)))
    return basis


class PlateModel:
    """The plate's heights (m, q), metres, at the disc's voxels from ``surrogate.bond_features`` (m, p), its
    two scales (top, bottom) fitted by least squares to the latest FIT_SHEETS simulated sheets (x, y) and
    its mean shape to all of them. The same
    ``predict`` and ``change`` as ``surrogate.ShapeModel``, which the search can use in its place."""

    def __init__(self, x: np.ndarray, y: np.ndarray, n: int):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        basis = bend_basis(n).reshape(-1, y.shape[1])  # (2 * c * c, q): one face's features
        if x.shape[1] != 2 * len(basis):
            raise ValueError(f"PlateModel: {x.shape[1]} features, the {n}-voxel sheet's two faces have "
                             f"{2 * len(basis)}")
        b = len(basis)
        fit = slice(-FIT_SHEETS, None)  # two numbers need few sheets; the latest are the search's own
        faces = np.stack([x[fit, :b] @ basis, x[fit, b:] @ basis], axis=-1)  # (m', q, 2)
        flat_y = remove_plane(y[fit], plane_basis(n, disc_mask(n)))
        fc = faces - faces.mean(axis=0)
        yc = flat_y - flat_y.mean(axis=0)
        a = fc.reshape(-1, 2)
        gram = a.T @ a
        # A face with no fibers in any sheet has no data: its scale is taken as the other's, mirrored.
        if gram[0, 0] <= 0 or gram[1, 1] <= 0:
            both = a[:, 0] - a[:, 1]
            s = float(both @ yc.ravel() / max(both @ both, 1e-30))
            self.scales = np.array([s, -s])
        else:
            self.scales = np.linalg.solve(gram, a.T @ yc.ravel())
        self.weights = np.concatenate([self.scales[0] * basis, self.scales[1] * basis])  # (p, q)
        self.y_mean = y.mean(axis=0) - x.mean(axis=0) @ self.weights

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Heights (M, q) for features (M, p)."""
        return self.y_mean + np.asarray(x, np.float64) @ self.weights

    def change(self, dx: np.ndarray, block: slice, outputs: np.ndarray | None = None) -> np.ndarray:
        """The change of the heights (M, q), or of the heights at ``outputs`` only, when the features in
        ``block`` change by dx (M, block's length) and the others stay."""
        return np.asarray(dx, np.float64) @ columns(self, "weights", block, outputs)


class Blend:
    """Two linear surrogates of the same features averaged with weights by their errors: the plate, whose two
    numbers are right from the first sheets but whose physics is approximate, and ``surrogate.ShapeModel``,
    which learns what the plate leaves out once it has the sheets to. Each model's weight is the other's
    mean squared error at the learned model's leave-one-out outputs (its leave-one-out error; the plate's
    error on the sheets it was fitted to, which two numbers barely bend towards), over the two."""

    def __init__(self, plate: PlateModel, learned, x: np.ndarray, y: np.ndarray):
        cols = learned.loo_outputs
        # Only the leave-one-out outputs: the full prediction of every sheet would cost q / len(cols) as much.
        fitted = plate.y_mean[cols] + np.asarray(x, np.float64) @ plate.weights[:, cols]
        miss = fitted - np.asarray(y, np.float64)[:, cols]
        plate_error = float(np.mean(miss ** 2))
        total = plate_error + learned.loo_error
        self.plate_weight = learned.loo_error / total if total > 0 else 1.0
        self.models = (plate, learned)
        self.weights = (self.plate_weight, 1.0 - self.plate_weight)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return sum(w * m.predict(x) for w, m in zip(self.weights, self.models))

    def change(self, dx: np.ndarray, block: slice, outputs: np.ndarray | None = None) -> np.ndarray:
        return sum(w * m.change(dx, block, outputs) for w, m in zip(self.weights, self.models))
