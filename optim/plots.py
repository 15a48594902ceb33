"""Run-folder figures: fiber layouts, target/evolved/difference height maps, error curves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim.grid import disc_mask  # noqa: E402
from sim.plot import FACE_STYLE, draw_fibers, height_panel  # noqa: E402


def fiber_layouts(path, patterns, n, titles):
    """Top face and bottom face (seen from below, i.e. mirrored in x) of each design, as in Fig. 3/4."""
    fig, axes = plt.subplots(len(patterns), 2, figsize=(6.4, 3.2 * len(patterns)), squeeze=False)
    disc = np.where(disc_mask(n), 1.0, np.nan).T
    for row, (pattern, title) in enumerate(zip(patterns, titles)):
        for col, face in enumerate(("top", "bottom")):
            ax = axes[row, col]
            ax.imshow(disc, origin="lower", cmap="Greys", vmin=0, vmax=4)
            for x0, y0, x1, y1 in getattr(pattern, face):
                if face == "bottom":  # turned over: x runs the other way
                    x0, x1 = n - 1 - x0, n - 1 - x1
                ax.plot([x0, x1], [y0, y1], color=FACE_STYLE[face]["color"], lw=2.5, solid_capstyle="round")
            ax.set_title(f"{title}: {face}" + (" (seen from below)" if face == "bottom" else ""), fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def height_comparison(path, target, tops, patterns, titles):
    """Per design: target, evolved (fibers drawn) and evolved - target, all in mm on one scale."""
    vmax = 1e3 * max(np.nanmax(np.abs(target)), max(np.nanmax(np.abs(t)) for t in tops))
    fig, axes = plt.subplots(len(tops), 3, figsize=(12.6, 3.8 * len(tops)), squeeze=False)
    for row, (top, pattern, title) in enumerate(zip(tops, patterns, titles)):
        height_panel(axes[row, 0], target, "target", vmax_mm=vmax)
        height_panel(axes[row, 1], top, f"{title}: evolved", pattern, vmax_mm=vmax)
        diff = top - target
        height_panel(axes[row, 2], diff, "evolved - target", vmax_mm=None, cmap="PuOr_r")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def error_curve(path, generations, best_by_trial, label="best error"):
    """Mean over trials of the best error per generation, with a +-1 standard deviation band (Fig. 5)."""
    best = np.asarray(best_by_trial) * 100
    mean, std = best.mean(axis=0), best.std(axis=0)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(generations, mean, color="C0", label=f"mean {label} over {len(best)} trial(s)")
    ax.fill_between(generations, mean - std, mean + std, color="C0", alpha=0.25, label="±1 std")
    ax.set_xlabel("generation")
    ax.set_ylabel("simulation error (%)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = ["draw_fibers", "error_curve", "fiber_layouts", "height_comparison"]
