"""A linear surrogate of the settled shape, fitted to the sheets a search has simulated, to screen its
candidates before any is simulated.

Only face-connected chains of fiber voxels carry tension, so the features of a design are the bonds its
fibers stiffen: pairs of face-adjacent fiber voxels along x and along y, on each face. A bond counts by the
length of the straight run it is part of: a short run of a stepped fiber passes its tension on to the soft
sheet over a shear-lag length and limits the strain far less than a run as long as that (``run_weights``).
They are blurred by a voxel (a fiber moved by one voxel acts almost alike) and pooled to at most 25 x 25
cells. Kernel ridge regression maps them to the top's heights on the disc; the ridge is picked by leave-one-out error. A
child's shape is predicted as its parent's simulated shape plus the model's difference between the two,
so the model only has to be right about the change, where a linear model is at its best.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from sim.fibers import fiber_mask
from sim.grid import disc_mask

CELLS = 25  # pooled features per side, at most
# A run of L bonds weighs 1 - exp(-L / RUN_LENGTH) per bond (0: every bond weighs 1). Fitted by the plate's
# R^2 on new random designs (2.8 mm voxels): best at 3-5 bonds on the 15-, 25- and 50-voxel sheets alike,
# the sheet's shear-lag length, about 11 mm (``bench/surrogate_quality.py``; NOTES, "Stepped fibers").
RUN_LENGTH = 4.0
RIDGES = (1e-3, 1e-2, 1e-1, 1.0, 10.0)  # times the kernel's mean diagonal
LOO_OUTPUTS = 256  # heights the leave-one-out choice of ridge looks at


def bond_features(genomes: np.ndarray, n: int) -> np.ndarray:
    """float32 (M, p): blurred, pooled bond maps (face, direction) of genomes (M, 2, k, 4)."""
    genomes = np.asarray(genomes)
    masks = np.zeros((len(genomes), 2, n, n), bool)
    for i, genome in enumerate(genomes):
        for face in range(2):
            for fiber in genome[face]:
                masks[i, face] |= fiber_mask(fiber, n)
    return pooled_bonds(masks)


def fiber_features(fibers: np.ndarray, n: int) -> np.ndarray:
    """float32 (C, p / 2): the features one face would have with only each fiber (C, 4) on it."""
    masks = np.stack([fiber_mask(fiber, n) for fiber in np.asarray(fibers)])[:, None]
    return pooled_bonds(masks)


def run_weights(bonds: np.ndarray, axis: int, scale: float) -> np.ndarray:
    """float32, the shape of ``bonds`` (bool): each bond's weight 1 - exp(-L / scale), where L is the number
    of bonds in the unbroken run along ``axis`` that it belongs to (0 where there is no bond)."""
    x = np.moveaxis(bonds, axis, -1)
    # Each run opens where a line steps from no bond to a bond and closes where it steps back; read row-major,
    # the runs' bonds come in order, so each run's length repeated over its bonds fills the bonds in order.
    edges = np.diff(np.pad(x.reshape(-1, x.shape[-1]), ((0, 0), (1, 1))).astype(np.int8), axis=1)
    lengths = np.flatnonzero(edges.ravel() == -1) - np.flatnonzero(edges.ravel() == 1)
    weight = np.zeros(x.shape, np.float32)
    weight[x] = 1 - np.exp(-np.repeat(lengths, lengths) / scale)
    return np.moveaxis(weight, -1, axis)


def pooled_bonds(masks: np.ndarray) -> np.ndarray:
    """float32 (M, F * 2 * c * c): the bonds of fiber masks (M, F, n, n) bool, weighted by their runs'
    lengths, blurred and pooled to c cells."""
    count, faces, n = masks.shape[0], masks.shape[1], masks.shape[-1]
    bonds = np.zeros((count, faces, 2, n, n), np.float32)
    along0, along1 = masks[:, :, :-1, :] & masks[:, :, 1:, :], masks[:, :, :, :-1] & masks[:, :, :, 1:]
    if RUN_LENGTH > 0:
        along0, along1 = run_weights(along0, 2, RUN_LENGTH), run_weights(along1, 3, RUN_LENGTH)
    bonds[:, :, 0, :-1, :] = along0
    bonds[:, :, 1, :, :-1] = along1
    bonds = gaussian_filter(bonds, sigma=(0, 0, 0, 1.0, 1.0), mode="constant")
    f = -(-n // CELLS)
    pad = (-n) % f
    bonds = np.pad(bonds, [(0, 0)] * 3 + [(0, pad), (0, pad)])
    m = (n + pad) // f
    return bonds.reshape(count, faces, 2, m, f, m, f).mean(axis=(4, 6)).reshape(count, -1)


class ShapeModel:
    """Kernel ridge regression (a linear kernel) from features (m, p) to heights (m, q), metres."""

    def __init__(self, x: np.ndarray, y: np.ndarray):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        self.x_mean, self.y_mean = x.mean(axis=0), y.mean(axis=0)
        self.xc = x - self.x_mean
        yc = y - self.y_mean
        k = self.xc @ self.xc.T
        s, u = np.linalg.eigh(k)
        s = np.clip(s, 0.0, None)
        uty = u.T @ yc
        scale = max(float(np.mean(np.diag(k))), 1e-12)
        cols = np.linspace(0, y.shape[1] - 1, min(LOO_OUTPUTS, y.shape[1])).astype(int)
        best = None
        for r in RIDGES:
            # The mean is fitted too, so the hat matrix is 1/m + K (K + r)^-1: the centred kernel's null
            # direction, the constant, must not count as a direction the ridge shrinks.
            shrink = s / (s + r * scale)
            hat = 1.0 / len(x) + (u ** 2) @ shrink
            residual = yc[:, cols] - u @ (shrink[:, None] * uty[:, cols])
            loo = float(np.mean((residual / np.maximum(1.0 - hat, 1e-9)[:, None]) ** 2))  # e_i = r_i / (1 - H_ii)
            if best is None or loo < best[0]:
                best = (loo, r)
        self.loo_error, self.ridge = best
        self.loo_outputs = cols
        self.alpha = u @ ((1.0 / (s + self.ridge * scale))[:, None] * uty)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Heights (M, q) for features (M, p)."""
        return self.y_mean + ((np.asarray(x, np.float64) - self.x_mean) @ self.xc.T) @ self.alpha

    def change(self, dx: np.ndarray, block: slice, outputs: np.ndarray | None = None) -> np.ndarray:
        """The change of the heights (M, q), or of the heights at ``outputs`` only, when the features in
        ``block`` change by dx (M, block's length) and the others stay."""
        return (np.asarray(dx, np.float64) @ self.xc[:, block].T) @ columns(self, "alpha", slice(None), outputs)


def columns(model, name: str, block: slice, outputs: np.ndarray | None) -> np.ndarray:
    """``model``'s matrix ``name`` at rows ``block`` and columns ``outputs`` (all: None), copied once per
    model: a search asks for the same outputs thousands of times, and each copy is megabytes."""
    if outputs is None:
        return getattr(model, name)[block]
    cache = model.__dict__.setdefault("_columns", {})
    key = (name, block.start, block.stop, block.step, np.asarray(outputs).tobytes())
    if key not in cache:
        cache[key] = np.ascontiguousarray(getattr(model, name)[block][:, outputs])
    return cache[key]


def disc_heights(tops: np.ndarray) -> np.ndarray:
    """float32 (M, q): tops (M, n, n) at the disc's voxels, the surrogate's outputs."""
    return np.asarray(tops)[:, disc_mask(tops.shape[-1])].astype(np.float32)


def full_tops(heights: np.ndarray, n: int) -> np.ndarray:
    """(M, n, n) from disc heights (M, q); zero off the disc, which no error reads."""
    out = np.zeros((len(heights), n, n))
    out[:, disc_mask(n)] = heights
    return out
