"""PNG figures: height maps in mm with the fibers drawn over them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from .grid import fiber_extent  # noqa: E402

FACE_STYLE = {"top": dict(color="black", lw=2.0, ls="-"), "bottom": dict(color="magenta", lw=2.0, ls="--")}
# The colour scale spans at least +-1 mm: the flat sheet's uniform 0.4 mm rise is not relief to blow up.
MIN_SCALE_MM = 1.0


def abs_max_mm(*arrays) -> float:
    """The largest finite |value| over the arrays (metres), in mm; 0 if there is none (a diverged sheet is NaN)."""
    finite = [np.abs(a[np.isfinite(a)]) for a in map(np.asarray, arrays)]
    return 1e3 * max((float(f.max()) for f in finite if f.size), default=0.0)


def shared_scale_mm(*arrays) -> float:
    """One symmetric colour scale (mm) for sheets shown side by side."""
    return max(abs_max_mm(*arrays), MIN_SCALE_MM)


def face_legend(ax, fontsize=7):
    """Which line is which face, whether or not each face has a fiber on the disc."""
    handles = [Line2D([], [], **FACE_STYLE[face], label=f"{face} fibers") for face in ("top", "bottom")]
    ax.legend(handles=handles, loc="upper right", fontsize=fontsize, framealpha=0.7)


def draw_fibers(ax, pattern, n: int, faces=("top", "bottom"), mirror_bottom: bool = False):
    """Each fiber where it lies on the n-voxel disc (clipped at its edge, as the template draws it); a fiber
    off the disc is not drawn. mirror_bottom: draw the bottom face as seen from below (x -> n - 1 - x)."""
    for face in faces:
        for fiber in getattr(pattern, face):
            extent = fiber_extent(fiber, n)
            if extent is None:
                continue
            (x0, y0), (x1, y1) = extent
            if face == "bottom" and mirror_bottom:
                x0, x1 = n - 1 - x0, n - 1 - x1
            ax.plot([x0, x1], [y0, y1], **FACE_STYLE[face], solid_capstyle="round")


def integer_ticks(ax):
    """Voxel axes count voxels: no fractional ticks."""
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def height_panel(ax, heights_m, title, pattern=None, vmax_mm=None, cmap="RdBu_r"):
    """One height map (n, n) in mm on a symmetric scale (its own unless ``vmax_mm`` is given), fibers over it."""
    h = np.asarray(heights_m) * 1e3
    vmax = vmax_mm or shared_scale_mm(heights_m)
    # Transposed so that x (= i) runs to the right and y (= j) upwards.
    im = ax.imshow(h.T, origin="lower", cmap=cmap, vmin=-vmax, vmax=vmax)
    if pattern is not None:
        draw_fibers(ax, pattern, h.shape[0])
        face_legend(ax)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (i)")
    ax.set_ylabel("y (j)")
    integer_ticks(ax)
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="height (mm)")
    return im


def save_heights(path, heights_m, titles, patterns=None):
    """One panel per sheet: top-face heights (n, n) in mm, fibers overlaid (top solid, bottom dashed), all
    sheets on one symmetric colour scale so that they compare at a glance."""
    fig = heights_figure(heights_m, titles, patterns)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def heights_figure(heights_m, titles, patterns=None):
    """The figure ``save_heights`` writes."""
    count = len(heights_m)
    cols = min(count, 4)
    rows = -(-count // cols)
    vmax = shared_scale_mm(*heights_m)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= count:
            ax.axis("off")
            continue
        height_panel(ax, heights_m[k], titles[k], None if patterns is None else patterns[k], vmax_mm=vmax)
    fig.tight_layout()
    return fig
