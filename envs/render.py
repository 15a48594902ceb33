"""rgb_array frames of FiberSheet-v0: target, fibers so far, and the simulated shape once known."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim.plot import draw_fibers, height_panel, integer_ticks, shared_scale_mm  # noqa: E402


def render_rgb(target, pattern, shape, error) -> np.ndarray:
    """uint8 (H, W, 3)."""
    panels = 2 if shape is None else 3
    fig, axes = plt.subplots(1, panels, figsize=(3.6 * panels, 3.2))
    vmax = shared_scale_mm(target) if shape is None else shared_scale_mm(target, shape)
    height_panel(axes[0], target, "target", vmax_mm=vmax)
    axes[1].imshow(np.where(np.isfinite(target), 1.0, np.nan).T, origin="lower", cmap="Greys", vmin=0, vmax=4)
    draw_fibers(axes[1], pattern, target.shape[0])
    integer_ticks(axes[1])
    axes[1].set_title(f"fibers: {len(pattern.top)} top (solid), {len(pattern.bottom)} bottom (dashed)", fontsize=9)
    if shape is not None:
        height_panel(axes[2], shape, f"simulated (error {error:.1%})", pattern, vmax_mm=vmax)
    fig.tight_layout()
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame
