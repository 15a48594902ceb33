"""From found markers to heights: the sheet's plane and frame, marker correspondence, transfer error."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from sim.grid import marker_centres_m

from .markers import Blob


class MarkerError(ValueError):
    """The markers cannot be matched to the layout; the message names the marker(s) and where."""


@dataclass
class Plane:
    centre: np.ndarray  # (3,) camera frame, metres
    normal: np.ndarray  # unit, pointing towards the camera (out of the top face)
    e1: np.ndarray
    e2: np.ndarray  # e1 x e2 = normal: the sheet's x, y seen from above

    def to_plane(self, points) -> tuple[np.ndarray, np.ndarray]:
        d = np.asarray(points) - self.centre
        return np.stack([d @ self.e1, d @ self.e2], axis=-1), d @ self.normal


def fit_plane(points: np.ndarray) -> Plane:
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre)
    normal = vt[2]
    if normal @ (-centre) < 0:  # the camera sits at the origin
        normal = -normal
    e1 = vt[0] - (vt[0] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    return Plane(centre, normal, e1, np.cross(normal, e1))


@dataclass
class Match:
    """layout_of[k] = the layout marker blob k is, or -1 (extra); scale, angle (rad), shift: the similarity
    taking layout positions (m) into the plane; rms_m: its residual over the matched markers."""

    layout_of: np.ndarray
    scale: float
    angle: float
    shift: np.ndarray
    rms_m: float


def _similarity(src, dst):
    """Least-squares scale, rotation angle and shift with dst ~ s R src + t (Umeyama, no reflection)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    h = a.T @ b
    angle = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    scale = float(np.sum((a @ rot.T) * b) / np.sum(a * a))
    return scale, float(angle), md - scale * ms @ rot.T


def _apply(layout, scale, angle):
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return scale * layout @ rot.T


def match_layout(q: np.ndarray, layout: np.ndarray, angles=None, tolerance_m: float = 0.006) -> Match:
    """Assign found in-plane positions q (N, 2) to layout positions (20, 2), fitting centre, rotation and scale.

    Every starting rotation in ``angles`` is tried; for each, assignment (Hungarian) and similarity fit
    alternate. A found marker farther than ``tolerance_m`` from its layout place counts as extra.
    """
    angles = np.deg2rad(np.arange(0, 360, 3)) if angles is None else np.asarray(angles)
    best = None
    for start in angles:
        scale, angle, shift = 1.0, float(start), q.mean(axis=0) - _apply(layout, 1.0, start).mean(axis=0)
        for _ in range(4):
            pred = _apply(layout, scale, angle) + shift
            cost = np.linalg.norm(q[:, None] - pred[None], axis=2)
            rows, cols = linear_sum_assignment(cost)
            good = cost[rows, cols] < max(tolerance_m, 3 * np.median(cost[rows, cols]))
            if good.sum() < 3:
                break
            scale, angle, shift = _similarity(layout[cols[good]], q[rows[good]])
        pred = _apply(layout, scale, angle) + shift
        cost = np.linalg.norm(q[:, None] - pred[None], axis=2)
        rows, cols = linear_sum_assignment(cost)
        keep = cost[rows, cols] < tolerance_m
        rms = float(np.sqrt(np.mean(cost[rows, cols][keep] ** 2))) if keep.any() else np.inf
        score = (-int(keep.sum()), rms)
        if best is None or score < best[0]:
            layout_of = np.full(len(q), -1)
            layout_of[rows[keep]] = cols[keep]
            best = (score, Match(layout_of, scale, angle, shift, rms))
    return best[1]


def _report(match: Match, blobs, plane_q, layout, intrinsics_project=None, what="capture"):
    found = set(match.layout_of[match.layout_of >= 0].tolist())
    extras = [k for k, j in enumerate(match.layout_of) if j < 0]
    if extras:
        where = "; ".join(f"pixel ({blobs[k].pixel[0]:.0f}, {blobs[k].pixel[1]:.0f})" for k in extras)
        warnings.warn(f"{what}: {len(extras)} green blob(s) match no marker and were ignored: {where}", stacklevel=3)
    missing = sorted(set(range(len(layout))) - found)
    if missing:
        pred = _apply(layout, match.scale, match.angle) + match.shift
        where = "; ".join(f"marker {j} (expected at {pred[j][0] * 1e3:+.0f}, {pred[j][1] * 1e3:+.0f} mm from the "
                          f"sheet centre{'' if intrinsics_project is None else ', pixel ' + intrinsics_project(j)})"
                          for j in missing)
        raise MarkerError(f"{what}: {len(missing)} of {len(layout)} markers not found: {where}")


@dataclass
class MarkerHeights:
    """Per layout marker j: pixel (u, v) and 3D point (m) in each capture, and height (m) above the
    uninflated sheet's plane."""

    baseline_pixel: np.ndarray
    inflated_pixel: np.ndarray
    baseline_point: np.ndarray
    inflated_point: np.ndarray
    heights_m: np.ndarray
    plane: Plane
    baseline_fit: Match
    inflated_fit: Match


def measure_heights(baseline: list[Blob], inflated: list[Blob], n: int, voxel_size_m: float) -> MarkerHeights:
    layout = marker_centres_m(n, voxel_size_m)
    if len(baseline) < 3 or len(inflated) < 3:
        raise MarkerError(f"found {len(baseline)} marker(s) uninflated and {len(inflated)} inflated; "
                          "need the sheet's 20 green dots in view")
    pts0 = np.array([b.point_m for b in baseline])
    plane = fit_plane(pts0)
    q0, _ = plane.to_plane(pts0)
    fit0 = match_layout(q0, layout)
    _report(fit0, baseline, q0, layout, what="uninflated capture")
    # Refit the plane on the matched markers only, so that an extra blob cannot tilt it.
    plane = fit_plane(pts0[fit0.layout_of >= 0])
    q0, h0 = plane.to_plane(pts0)
    pts1 = np.array([b.point_m for b in inflated])
    q1, h1 = plane.to_plane(pts1)
    # Inflation moves the markers outwards and up but hardly turns the sheet: search near the first fit.
    fit1 = match_layout(q1, layout, angles=fit0.angle + np.deg2rad(np.arange(-15, 16, 3)), tolerance_m=0.012)
    _report(fit1, inflated, q1, layout, what="inflated capture")

    m = len(layout)
    out = {key: np.zeros((m, size)) for key, size in (("bp", 2), ("ip", 2), ("b3", 3), ("i3", 3))}
    heights = np.zeros(m)
    base_h = np.zeros(m)
    for k, j in enumerate(fit0.layout_of):
        if j >= 0:
            out["bp"][j], out["b3"][j], base_h[j] = baseline[k].pixel, baseline[k].point_m, h0[k]
    for k, j in enumerate(fit1.layout_of):
        if j >= 0:
            out["ip"][j], out["i3"][j], heights[j] = inflated[k].pixel, inflated[k].point_m, h1[k]
    return MarkerHeights(out["bp"], out["ip"], out["b3"], out["i3"], heights - base_h, plane, fit0, fit1)


def remove_tilt(real: np.ndarray, simulated: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """real heights with the least-squares plane (offset and tilt) of real - simulated removed.

    The simulated heights carry no rigid motion (it is removed over all voxels); a real sheet's resting
    pose on the table adds one, which is not a shape error.
    """
    a = np.column_stack([np.ones(len(xy)), xy])
    coef, *_ = np.linalg.lstsq(a, real - simulated, rcond=None)
    return real - a @ coef
