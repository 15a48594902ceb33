"""Figures of a calibration: each capture's marker heights before and after, the errors, the search."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .identify import level  # noqa: E402


def capture_heights(path, title, measured, before, after, xy, error_before, error_after):
    """Simulated against measured marker heights (mm), each measured set levelled to its simulation (the
    resting tilt removed, as the transfer error does); before on the left, after on the right."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.2), sharex=True, sharey=True)
    lim = 1e-3
    for ax, sim, error, when in ((axes[0], before, error_before, "before"), (axes[1], after, error_after, "after")):
        if error is None:
            ax.set_title(f"{when}: the sheet did not settle")
            continue
        real = level(measured, sim, xy) * 1e3
        ax.scatter(sim * 1e3, real, s=18)
        for j, (u, v) in enumerate(zip(sim * 1e3, real)):
            ax.annotate(str(j), (u, v), xytext=(3, 3), textcoords="offset points", fontsize=6, color="grey")
        lim = max(lim, np.abs(sim).max() * 1e3, np.abs(real).max())
        ax.set_title(f"{when}: transfer error {error:.1%}")
        ax.set_xlabel("simulated height (mm)")
    lim *= 1.1
    for ax in axes:
        ax.plot([-lim, lim], [-lim, lim], color="grey", lw=1)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
    axes[0].set_ylabel("measured height, tilt removed (mm)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def errors(path, captures):
    """Each capture's transfer error before and after, the held-out ones hatched."""
    names = [f"{k}: {c['folder'].rstrip('/').split('/')[-1]}" for k, c in enumerate(captures)]
    value = lambda c, key: np.nan if c[key] is None else 100 * c[key]  # noqa: E731
    idx = np.arange(len(captures))
    fig, ax = plt.subplots(figsize=(max(5, 1.1 * len(captures) + 2), 4))
    for offset, key, label in ((-0.2, "transfer_error_before", "before"), (0.2, "transfer_error_after", "after")):
        bars = ax.bar(idx + offset, [value(c, key) for c in captures], 0.4, label=label)
        for bar, c in zip(bars, captures):
            if c["role"] == "held-out":
                bar.set_hatch("//")
    ax.set_xticks(idx, names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("transfer error (%)")
    ax.set_title("before and after calibration (hatched: held out)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def search(path, history, polish, start_cost):
    """The best cost so far: the starting sheet, each CMA-ES generation, then each chord step (kept or not)."""
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(6, 3.8))
    gens = [h["generation"] + 1 for h in history]
    ax.plot([0] + gens, [100 * start_cost] + [100 * h["best_cost"] for h in history], marker="o",
            label="CMA-ES best so far (0: the starting sheet)")
    if polish:
        steps = [gens[-1] + k + 1 for k in range(len(polish))]
        kept = [100 * p["cost"] for p in polish]
        ax.scatter(steps, kept, marker="s", c=["C2" if p["accepted"] else "C3" for p in polish],
                   label="chord steps (green: kept, red: not)", zorder=3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("generation, then chord step")
    ax.set_ylabel("mean transfer error (%)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
