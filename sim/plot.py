"""PNG figures: height maps in mm with the fibers drawn over them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FACE_STYLE = {"top": dict(color="black", lw=2.0, ls="-"), "bottom": dict(color="magenta", lw=2.0, ls="--")}


def draw_fibers(ax, pattern, faces=("top", "bottom")):
    for face in faces:
        for k, (x0, y0, x1, y1) in enumerate(getattr(pattern, face)):
            ax.plot([x0, x1], [y0, y1], **FACE_STYLE[face], label=face if k == 0 else None)


def height_panel(ax, heights_m, title, pattern=None, vmax_mm=None, cmap="RdBu_r"):
    h = np.asarray(heights_m) * 1e3
    vmax = vmax_mm or max(float(np.nanmax(np.abs(h))), 1e-6)
    # Transposed so that x (= i) runs to the right and y (= j) upwards.
    im = ax.imshow(h.T, origin="lower", cmap=cmap, vmin=-vmax, vmax=vmax)
    if pattern is not None:
        draw_fibers(ax, pattern)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (i)")
    ax.set_ylabel("y (j)")
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="height (mm)")
    return im


def save_heights(path, heights_m, titles, patterns=None):
    """One panel per sheet: top-face heights (n, n) in mm, fibers overlaid (top solid, bottom dashed)."""
    count = len(heights_m)
    cols = min(count, 4)
    rows = -(-count // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= count:
            ax.axis("off")
            continue
        height_panel(ax, heights_m[k], titles[k], None if patterns is None else patterns[k])
        if k == 0 and patterns is not None and (patterns[0].top or patterns[0].bottom):
            ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
