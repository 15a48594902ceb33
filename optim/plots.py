"""Run-folder figures: fiber layouts, target/evolved/difference height maps, error curves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from sim.grid import disc_mask  # noqa: E402
from sim.metrics import plane_basis, remove_plane  # noqa: E402
from sim.plot import draw_fibers, height_panel, shared_scale_mm  # noqa: E402


def fiber_layouts(path, patterns, n, titles):
    """Top face and bottom face (seen from below, i.e. mirrored in x) of each design, as in Fig. 3/4; each
    fiber clipped to the disc, as the template draws it."""
    fig, axes = plt.subplots(len(patterns), 2, figsize=(6.4, 3.2 * len(patterns)), squeeze=False)
    disc = np.where(disc_mask(n), 1.0, np.nan).T
    for row, (pattern, title) in enumerate(zip(patterns, titles)):
        for col, face in enumerate(("top", "bottom")):
            ax = axes[row, col]
            ax.imshow(disc, origin="lower", cmap="Greys", vmin=0, vmax=4)
            draw_fibers(ax, pattern, n, faces=(face,), mirror_bottom=True)
            ax.set_title(f"{title}: {face}" + (" (seen from below)" if face == "bottom" else ""), fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def height_comparison(path, target, tops, patterns, titles, align=None):
    """Per design: target, evolved (fibers drawn) and evolved - target, in mm. The target and the designs
    share one symmetric scale, and the differences another. align="plane" (a user's target): the
    difference is shown with its least-squares offset and tilt removed, as the error counts it."""
    vmax = shared_scale_mm(target, *tops)
    inside = np.isfinite(target)
    diffs = []
    for top in tops:
        diff = np.asarray(top, float) - target
        if align == "plane" and np.isfinite(diff[inside]).all():
            diff[inside] = remove_plane(diff[inside], plane_basis(target.shape[0], inside))
        diffs.append(diff)
    dmax = shared_scale_mm(*diffs)
    label = "evolved - target" + (" (offset and tilt removed)" if align == "plane" else "")
    fig, axes = plt.subplots(len(tops), 3, figsize=(12.6, 3.8 * len(tops)), squeeze=False)
    for row, (top, diff, pattern, title) in enumerate(zip(tops, diffs, patterns, titles)):
        height_panel(axes[row, 0], target, "target", vmax_mm=vmax)
        height_panel(axes[row, 1], top, f"{title}: evolved", pattern, vmax_mm=vmax)
        height_panel(axes[row, 2], diff, label, vmax_mm=dmax, cmap="PuOr_r")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def error_curve(path, generations, best_by_trial, label="best error"):
    """Mean over trials of the best error per generation, with a +-1 standard deviation band (Fig. 5)."""
    best = np.asarray(best_by_trial) * 100
    mean, std = best.mean(axis=0), best.std(axis=0)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(generations, mean, color="C0", label=f"mean {label} over {len(best)} trial(s)",
            marker="o" if len(mean) < 3 else None)  # a run that stopped at once is still a visible point
    ax.fill_between(generations, mean - std, mean + std, color="C0", alpha=0.25, label="±1 std")
    ax.set_xlabel("generation")
    ax.set_ylabel("simulation error (%)")
    ax.set_ylim(bottom=min(0.0, float((mean - std).min())))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def target_rows(path, targets, shapes, names, columns, errors, patterns=None):
    """One row per target: the target, then each column's shape for it (``shapes[c][r]``, (n, n) metres) with its
    error (``errors[c][r]``), on one symmetric scale per row. Each shape is drawn with its least-squares offset
    and tilt to the target removed, as a user's target is scored. patterns: ``[c][r]`` FiberPatterns or None."""
    cols = 1 + len(columns)
    fig, axes = plt.subplots(len(targets), cols, figsize=(4.2 * cols, 3.6 * len(targets)), squeeze=False)
    for r, (target, name) in enumerate(zip(targets, names)):
        inside = np.isfinite(target)
        basis = plane_basis(target.shape[0], inside)
        row = []
        for c in range(len(columns)):
            shape = np.array(shapes[c][r], float)
            if np.isfinite(shape[inside]).all():
                shape[inside] = target[inside] + remove_plane(shape[inside] - target[inside], basis)
            row.append(shape)
        vmax = shared_scale_mm(target, *row)
        height_panel(axes[r, 0], target, f"{name}: target", vmax_mm=vmax)
        for c, (shape, column) in enumerate(zip(row, columns)):
            pattern = None if patterns is None else patterns[c][r]
            height_panel(axes[r, c + 1], shape, f"{column}: {errors[c][r]:.1%}", pattern, vmax_mm=vmax)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


__all__ = ["draw_fibers", "error_curve", "fiber_layouts", "height_comparison", "target_rows"]
