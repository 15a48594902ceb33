"""``fibersheet capture``: two captures and a design in, marker heights and the transfer error (Eq. 2) out.

The folder it writes is self-contained, so ``fibersheet calibrate`` can read it alone: ``design.json`` is
the design measured with its sheet, ``markers.json`` each marker's pixels, points and ``height_m``.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim import SheetSpec, simulate  # noqa: E402
from sim.designs import read_design_file  # noqa: E402
from sim.grid import marker_centres_m  # noqa: E402
from sim.metrics import marker_heights, transfer_error  # noqa: E402

from .capture import Capture, capture_live, check_capture_file, load_capture  # noqa: E402
from .captured import MARKERS_FILE, write_design  # noqa: E402
from .markers import find_markers  # noqa: E402
from .register import MarkerHeights, measure_heights, remove_tilt  # noqa: E402


def transfer(real: MarkerHeights, simulated_top: np.ndarray, spec: SheetSpec) -> dict:
    """Eq. 2 between real and simulated marker heights, raw and with the sheet's resting tilt removed."""
    sim_m = marker_heights(simulated_top)
    xy = marker_centres_m(spec.diameter_voxels, spec.voxel_size_m)
    level = remove_tilt(real.heights_m, sim_m, xy)
    return {
        "transfer_error": transfer_error(simulated_top, level),
        "transfer_error_raw": transfer_error(simulated_top, real.heights_m),
        "markers": [{"marker": j, "simulated_m": float(sim_m[j]), "real_m": float(level[j]),
                     "real_raw_m": float(real.heights_m[j]), "difference_m": float(level[j] - sim_m[j])}
                    for j in range(len(sim_m))],
    }


def run_capture(out: Path, design_path: Path, baseline=None, inflated=None, live: bool = False, trial=None,
                spec: SheetSpec | None = None, device: str = "cpu", wait=input) -> dict:
    """spec: the sheet; None takes the one the design file was made for (or the default for a bare pattern),
    and one that contradicts the file's is an error (``sim.designs``)."""
    out = Path(out)
    found = read_design_file(design_path, spec)
    designs, spec = found.designs, found.sheet
    if trial is None:
        trial = found.best
    if not 0 <= trial < len(designs):
        raise ValueError(f"{design_path} holds {len(designs)} design(s); there is no design {trial}")
    if live:
        base = capture_live()
        wait("Uninflated sheet captured. Inflate it, then press Enter... ")
        infl = capture_live()
    else:
        if baseline is None or inflated is None:
            raise ValueError("give --baseline and --inflated recordings (.bag/.db3/.npz), or --live")
        # Both files are checked before either is read, so a typo in the second is not found minutes later.
        check_capture_file(baseline, "baseline")
        check_capture_file(inflated, "inflated")
        base, infl = load_capture(baseline, what="baseline"), load_capture(inflated, what="inflated")
    real = measure_heights(find_markers(base), find_markers(infl), spec.diameter_voxels, spec.voxel_size_m)
    result = simulate(designs[trial], spec=spec, device=device, check=True)
    report = transfer(real, result.top[0], spec)
    report["design"] = {"file": str(design_path), "index": trial}

    out.mkdir(parents=True, exist_ok=True)
    if live:
        base.save_npz(out / "baseline.npz")
        infl.save_npz(out / "inflated.npz")
    markers = [{"marker": j, "baseline_pixel": real.baseline_pixel[j].tolist(),
                "inflated_pixel": real.inflated_pixel[j].tolist(), "baseline_point_m": real.baseline_point[j].tolist(),
                "inflated_point_m": real.inflated_point[j].tolist(), "height_m": float(real.heights_m[j])}
               for j in range(len(real.heights_m))]
    write_design(out, designs[trial], spec, source=f"{Path(design_path).name} design {trial}")
    (out / MARKERS_FILE).write_text(json.dumps({"markers": markers, "plane_normal": real.plane.normal.tolist(),
                                                  "fit_rms_m": real.baseline_fit.rms_m}, indent=1))
    (out / "transfer.json").write_text(json.dumps(report, indent=1))
    plot_markers(out / "markers.png", infl, real.inflated_pixel)
    plot_heights(out / "heights.png", report)
    return report


def plot_markers(path, capture: Capture, pixels):
    fig, ax = plt.subplots(figsize=(9, 5.5))
    ax.imshow(capture.color)
    for j, (u, v) in enumerate(pixels):
        ax.plot(u, v, "o", mfc="none", mec="yellow", ms=10)
        ax.annotate(str(j), (u, v), xytext=(6, -6), textcoords="offset points", color="yellow", fontsize=9)
    ax.set_title("inflated capture: matched markers")
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_heights(path, report):
    sim_mm = np.array([m["simulated_m"] for m in report["markers"]]) * 1e3
    real_mm = np.array([m["real_m"] for m in report["markers"]]) * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    idx = np.arange(len(sim_mm))
    axes[0].bar(idx - 0.2, sim_mm, 0.4, label="simulated")
    axes[0].bar(idx + 0.2, real_mm, 0.4, label="real")
    axes[0].set_xlabel("marker")
    axes[0].set_ylabel("height (mm)")
    axes[0].legend()
    lim = 1.1 * max(np.abs(sim_mm).max(), np.abs(real_mm).max(), 1e-3)
    axes[1].plot([-lim, lim], [-lim, lim], color="grey", lw=1)
    axes[1].scatter(sim_mm, real_mm)
    axes[1].set_xlabel("simulated (mm)")
    axes[1].set_ylabel("real (mm)")
    axes[1].set_title(f"transfer error {report['transfer_error']:.1%}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
