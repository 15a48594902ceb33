"""Synthetic D415-like captures of a sheet with known heights, for testing the capture pipeline without a camera.

``render`` ray-casts nothing fancy: it splats a dense sampling of the sheet's top surface (and a table
below it) into a pinhole camera with a z-buffer, paints the 20 markers green, and adds depth noise and
the D415's 1 mm depth quantization. ``record`` pushes such frames through the RealSense SDK's
``software_device`` into a recording that ``capture.read_recording`` plays back like a real one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from sim import FiberPattern, hand_saddle
from sim.grid import marker_centres_m

from .capture import Capture, Intrinsics, load_sdk

D415_COLOR = Intrinsics(width=1280, height=720, fx=920.0, fy=920.0, ppx=640.0, ppy=360.0)
SHEET_RGB = (225, 175, 150)
MARKER_RGB = (40, 190, 60)
TABLE_RGB = (90, 90, 95)


def _rotation(tilt_x_deg, tilt_y_deg, yaw_deg):
    ax, ay, az = np.deg2rad([tilt_x_deg, tilt_y_deg, yaw_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    down = np.diag([1.0, -1.0, -1.0])  # camera looks down the sheet's -z; image y runs along -y
    return down @ rx @ ry @ rz


def render(top_heights_m: np.ndarray, voxel_size_m: float, *, intrinsics: Intrinsics = D415_COLOR,
           distance_m: float = 0.45, tilt_deg=(0.0, 0.0), yaw_deg: float = 0.0, in_plane_scale: float = 1.0,
           marker_radius_m: float = 0.004, noise_m: float = 0.0005, rng=None, extra_blob=None) -> Capture:
    """One frame of the sheet whose top face has heights ``top_heights_m`` (n, n) on the voxel grid.

    in_plane_scale stretches the sheet in its plane (an inflated sheet grows); extra_blob = (x, y, r) in
    metres paints one more green dot on the sheet (a stray mark).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    n = top_heights_m.shape[0]
    c = (n - 1) / 2.0
    axis = (np.arange(n) - c) * voxel_size_m
    filled = np.where(np.isfinite(top_heights_m), top_heights_m, np.nanmean(top_heights_m))
    height_at = RegularGridInterpolator((axis, axis), filled, bounds_error=False, fill_value=None)
    radius = n * voxel_size_m / 2.0
    step = 0.25 * distance_m / intrinsics.fx  # a quarter pixel on the sheet: no holes in the splat
    g = np.arange(-radius, radius + step, step)
    x, y = np.meshgrid(g, g, indexing="ij")
    inside = x**2 + y**2 < (radius - 0.5 * voxel_size_m) ** 2
    x, y = x[inside], y[inside]
    z = height_at(np.stack([x, y], axis=1))
    colors = np.tile(np.array(SHEET_RGB, np.uint8), (len(x), 1))
    dots = [tuple(m) + (marker_radius_m,) for m in marker_centres_m(n, voxel_size_m)]
    if extra_blob is not None:
        dots.append(tuple(extra_blob))
    for mx, my, mr in dots:
        colors[(x - mx) ** 2 + (y - my) ** 2 < mr**2] = MARKER_RGB
    pts = np.stack([x * in_plane_scale, y * in_plane_scale, z], axis=1)
    table = 2.5 * radius
    tx, ty = np.meshgrid(np.arange(-table, table, 4 * step), np.arange(-table, table, 4 * step), indexing="ij")
    table_pts = np.stack([tx.ravel(), ty.ravel(), np.full(tx.size, -0.02)], axis=1)
    pts = np.concatenate([pts, table_pts])
    colors = np.concatenate([colors, np.tile(np.array(TABLE_RGB, np.uint8), (len(table_pts), 1))])

    cam = pts @ _rotation(*tilt_deg, yaw_deg).T + np.array([0.0, 0.0, distance_m])
    u = np.round(intrinsics.fx * cam[:, 0] / cam[:, 2] + intrinsics.ppx).astype(int)
    v = np.round(intrinsics.fy * cam[:, 1] / cam[:, 2] + intrinsics.ppy).astype(int)
    ok = (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height) & (cam[:, 2] > 0)
    u, v, zc, colors = u[ok], v[ok], cam[ok, 2], colors[ok]
    order = np.argsort(-zc)  # far first, so the nearest point writes last
    depth = np.zeros((intrinsics.height, intrinsics.width), np.float32)
    color = np.zeros((intrinsics.height, intrinsics.width, 3), np.uint8)
    depth[v[order], u[order]] = zc[order]
    color[v[order], u[order]] = colors[order]
    seen = depth > 0
    noisy = depth + rng.normal(scale=noise_m, size=depth.shape)
    depth = np.where(seen, np.round(noisy * 1000.0) / 1000.0, 0.0).astype(np.float32)  # z16, 1 mm units
    return Capture(depth, color, intrinsics)


def record(path, frames: list[Capture]) -> Path:
    """Write frames through pyrealsense2's software_device into a recording (SDK 2.59+ writes .db3)."""
    rs = load_sdk()
    path = Path(path)
    intr = frames[0].intrinsics
    ri = rs.intrinsics()
    ri.width, ri.height, ri.fx, ri.fy, ri.ppx, ri.ppy = intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy
    ri.model, ri.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    device = rs.software_device()
    sensors, profiles = [], []
    for name, kind, fmt, bpp, uid in (("Depth", rs.stream.depth, rs.format.z16, 2, 0),
                                      ("Color", rs.stream.color, rs.format.rgb8, 3, 1)):
        sensor = device.add_sensor(name)
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid, stream.fmt, stream.bpp = kind, 0, uid, fmt, bpp
        stream.width, stream.height, stream.fps, stream.intrinsics = intr.width, intr.height, 30, ri
        profiles.append(sensor.add_video_stream(stream))
        sensors.append(sensor)
    sensors[0].add_read_only_option(rs.option.depth_units, 0.001)
    same = rs.extrinsics()
    same.rotation, same.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    profiles[0].register_extrinsics_to(profiles[1], same)  # depth is rendered in the colour camera
    device.create_matcher(rs.matchers.default)
    recorder = rs.recorder(str(path), device)
    sync = rs.syncer()
    for sensor, profile in zip(sensors, profiles):
        sensor.open(profile)
        sensor.start(sync)
    for k, cap in enumerate(frames):
        z16 = np.round(cap.depth_m * 1000.0).astype(np.uint16)
        streams = ((sensors[0], profiles[0], z16, 2), (sensors[1], profiles[1], cap.color, 3))
        for sensor, profile, pixels, bpp in streams:
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = np.ascontiguousarray(pixels), intr.width * bpp, bpp
            f.timestamp, f.domain, f.frame_number = k * 33.3, rs.timestamp_domain.hardware_clock, k
            f.profile = profile.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        sync.wait_for_frames(2000)
    for sensor in sensors:
        sensor.stop()
        sensor.close()
    del recorder  # closing the recorder finishes the file
    return path



def measured_markers(true_heights_m: np.ndarray, diameter_voxels: int, voxel_size_m: float, *,
                     noise_m: float = 0.0001, tilt_deg: float = 1.0, rng=None) -> np.ndarray:
    """Marker heights (20,), metres, as a capture reports them for a sheet whose true marker heights are
    ``true_heights_m``: Gaussian noise of ``noise_m`` per marker (this module's D415 frames give about
    0.1 mm RMS after capture's averaging) and the sheet's resting pose on the table (an offset, and a tilt
    of ``tilt_deg`` in a random direction), which the transfer error removes."""
    rng = np.random.default_rng(0) if rng is None else rng
    xy = marker_centres_m(diameter_voxels, voxel_size_m)
    direction = rng.uniform(0, 2 * np.pi)
    slope = np.tan(np.deg2rad(tilt_deg))
    pose = rng.normal(scale=0.001) + slope * (np.cos(direction) * xy[:, 0] + np.sin(direction) * xy[:, 1])
    return np.asarray(true_heights_m, float) + pose + rng.normal(scale=noise_m, size=len(xy))


def calibration_designs(n: int = 25) -> dict[str, FiberPattern]:
    """Designs for synthetic calibrations, drawn on a 25 grid and scaled to n: three whose heights answer the
    growth and the fiber stiffness differently (the hand saddle's barely tell the two apart, six stripes on
    the top face in the opposite sense, stripes crossed between the faces otherwise) and an asymmetric one
    to hold out."""
    def scale(*fibers):
        return tuple(tuple(int(round(v * (n - 1) / 24)) for v in f) for f in fibers)

    rows = [(0, y, 24, y) for y in (2, 6, 10, 14, 18, 22)]
    crossed = [(0, y, 24, y) for y in (4, 8, 12, 16, 20)], [(x, 0, x, 24) for x in (4, 8, 12, 16, 20)]
    return {"saddle": hand_saddle(n), "stripes": FiberPattern(top=scale(*rows)),
            "crossed": FiberPattern(top=scale(*crossed[0]), bottom=scale(*crossed[1])),
            "asymmetric": FiberPattern(top=scale((2, 3, 20, 18), (5, 21, 16, 1)),
                                       bottom=scale((0, 12, 24, 12), (10, 1, 11, 23)))}
