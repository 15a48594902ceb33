"""Find the painted green fiducial dots in a capture and put each in 3D."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from matplotlib.colors import rgb_to_hsv
from scipy import ndimage

from .capture import Capture


@dataclass
class Blob:
    pixel: tuple[float, float]  # (u, v): column, row of the centroid
    area_px: int
    depth_m: float  # interquartile mean depth over the blob's valid pixels
    point_m: np.ndarray  # (3,) camera frame
    diameter_m: float  # estimated physical size


def green_mask(color: np.ndarray, hue=(0.22, 0.47), min_saturation=0.35, min_value=0.2) -> np.ndarray:
    hsv = rgb_to_hsv(color.astype(np.float32) / 255.0)
    return (hsv[..., 0] >= hue[0]) & (hsv[..., 0] <= hue[1]) & (hsv[..., 1] >= min_saturation) & \
        (hsv[..., 2] >= min_value)


def find_markers(capture: Capture, diameter_range_m=(0.003, 0.02)) -> list[Blob]:
    """Green connected components of plausible physical size, with a robust depth each.

    A blob's size in metres is estimated from its pixel area and its depth; blobs outside
    ``diameter_range_m`` (specks, green objects in the background) are dropped with a warning.
    """
    labels, count = ndimage.label(green_mask(capture.color))
    if count == 0:
        return []
    index = np.arange(1, count + 1)
    areas = ndimage.sum_labels(np.ones_like(labels), labels, index)
    centres = ndimage.center_of_mass(np.ones_like(labels), labels, index)
    depth = capture.depth_m
    intr = capture.intrinsics
    blobs, rejected = [], []
    for k, (area, (row, col)) in enumerate(zip(areas, centres), start=1):
        values = depth[labels == k]
        values = values[values > 0]
        if len(values) == 0:
            rejected.append(f"({col:.0f}, {row:.0f}): no depth reading")
            continue
        # Robust and unbiased: the mean of the readings between the blob's quartiles (a plain median
        # would snap to the sensor's 1 mm depth steps).
        lo, hi = np.percentile(values, [25, 75])
        z = float(values[(values >= lo) & (values <= hi)].mean())
        diameter = 2.0 * np.sqrt(area / np.pi) * z / intr.fx
        if not diameter_range_m[0] <= diameter <= diameter_range_m[1]:
            rejected.append(f"({col:.0f}, {row:.0f}): {diameter * 1e3:.1f} mm across")
            continue
        blobs.append(Blob((float(col), float(row)), int(area), z, intr.deproject(col, row, z), float(diameter)))
    if rejected:
        warnings.warn(f"ignored {len(rejected)} green blob(s) of implausible size at pixel " + "; ".join(rejected),
                      stacklevel=2)
    return blobs
