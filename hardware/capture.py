"""Aligned depth + colour captures from a RealSense D415: live, from a recording, or from a plain .npz.

A ``Capture`` holds depth in metres (H, W) aligned to the colour image (H, W, 3) uint8 RGB, and the colour
stream's pinhole intrinsics. Frames are averaged over a few captures (depth: per-pixel mean of the
valid readings, so dropouts do not count) to cut the D415's depth noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class CameraError(RuntimeError):
    """No camera, no SDK, or an unreadable recording; the message says which and what to do."""


@dataclass
class Intrinsics:
    """Pinhole model of the colour stream (pixels). Distortion is ignored: the D415's colour stream
    reports none (Brown-Conrady coefficients of zero)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float

    def deproject(self, u, v, depth_m) -> np.ndarray:
        """3D points (..., 3) in metres, camera frame (x right, y down, z forward), as rs2_deproject_pixel_to_point."""
        u, v, depth_m = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float), np.asarray(depth_m, float))
        return np.stack([(u - self.ppx) / self.fx * depth_m, (v - self.ppy) / self.fy * depth_m, depth_m], axis=-1)

    @classmethod
    def from_rs(cls, intr) -> Intrinsics:
        return cls(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy))


@dataclass
class Capture:
    """As a .npz (``save_npz``/``load_npz``): ``depth_m`` float32 (H, W), ``color`` uint8 (H, W, 3) and
    ``intrinsics`` float64 (6,) = width, height, fx, fy, ppx, ppy (pixels)."""

    depth_m: np.ndarray  # float32 (H, W), metres, 0 where the camera has no reading
    color: np.ndarray  # uint8 (H, W, 3), RGB
    intrinsics: Intrinsics

    def save_npz(self, path):
        i = self.intrinsics
        np.savez_compressed(path, depth_m=self.depth_m, color=self.color,
                            intrinsics=np.array([i.width, i.height, i.fx, i.fy, i.ppx, i.ppy], dtype=np.float64))


def load_npz(path) -> Capture:
    path = Path(path)
    if not path.exists():
        raise CameraError(f"{path}: no such capture file")
    try:
        with np.load(path, allow_pickle=False) as data:
            depth, color, intr = data["depth_m"], data["color"], data["intrinsics"]
    except (KeyError, ValueError, OSError) as exc:
        raise CameraError(f"{path}: not a capture .npz with depth_m, color and intrinsics ({exc})") from None
    if depth.ndim != 2 or color.shape != depth.shape + (3,) or intr.shape != (6,):
        raise CameraError(f"{path}: depth {depth.shape}, color {color.shape} and intrinsics {intr.shape} do not fit")
    w, h, fx, fy, ppx, ppy = intr.tolist()
    return Capture(depth.astype(np.float32), color.astype(np.uint8), Intrinsics(int(w), int(h), fx, fy, ppx, ppy))


def load_sdk():
    """The pyrealsense2 module, or a CameraError that says why it is missing and how to get it."""
    try:
        import pyrealsense2 as rs
    except ModuleNotFoundError as exc:
        if exc.name != "pyrealsense2":
            raise CameraError(f"the RealSense SDK (pyrealsense2) cannot load: {exc}") from None
        raise CameraError("the RealSense SDK is not installed: pip install 'fibersheet[hardware]'") from None
    except (ImportError, OSError) as exc:
        # Installed, but its compiled library needs the system's libusb, which pip cannot install.
        raise CameraError(f"the RealSense SDK (pyrealsense2) is installed but cannot load ({exc}); it needs the "
                          "system's libusb: apt-get install libusb-1.0-0") from None
    return rs


def _average(rs, pipeline, frames: int, timeout_ms: int, align) -> Capture:
    depths, colors, intr = [], [], None
    for _ in range(frames):
        try:
            fs = pipeline.wait_for_frames(timeout_ms)
        except RuntimeError as exc:
            if depths:
                break  # a recording that ran out: average what came
            raise CameraError(f"no frames arrived within {timeout_ms} ms ({exc})") from None
        fs = align.process(fs)
        d, c = fs.get_depth_frame(), fs.get_color_frame()
        if not d or not c:
            continue
        depths.append(np.asanyarray(d.get_data()).astype(np.float32) * d.get_units())
        colors.append(np.asanyarray(c.get_data()).copy())
        intr = Intrinsics.from_rs(c.profile.as_video_stream_profile().get_intrinsics())
    if not depths:
        raise CameraError("the stream delivered no depth and colour frame pair")
    stack = np.stack(depths)
    valid = stack > 0
    # The mean of the valid readings, not their median: a median snaps back onto the 1 mm depth steps
    # that the noise had dithered, and so keeps the quantization error.
    counts = valid.sum(axis=0)
    depth = np.where(counts > 0, np.where(valid, stack, 0.0).sum(axis=0) / np.maximum(counts, 1), 0.0)
    color = np.mean(np.stack(colors).astype(np.float32), axis=0).round().astype(np.uint8)
    return Capture(np.nan_to_num(depth).astype(np.float32), color, intr)


def read_recording(path, frames: int = 5, timeout_ms: int = 3000) -> Capture:
    """Play a recorded file (.bag, or .db3 as SDK 2.59+ records) back, not in real time, and average frames."""
    path = Path(path)
    if not path.exists():
        raise CameraError(f"{path}: no such recording")
    rs = load_sdk()
    pipeline, config = rs.pipeline(), rs.config()
    try:
        config.enable_device_from_file(str(path), repeat_playback=False)  # its streams are what was recorded
        profile = pipeline.start(config)
    except RuntimeError as exc:
        raise CameraError(f"{path}: the SDK cannot play this recording ({exc})") from None
    try:
        profile.get_device().as_playback().set_real_time(False)
        return _average(rs, pipeline, frames, timeout_ms, rs.align(rs.stream.color))
    finally:
        pipeline.stop()


def capture_live(frames: int = 10, timeout_ms: int = 5000) -> Capture:
    """Stream from an attached D415 at its usual 1280x720 @ 30 fps depth and colour, aligned to colour."""
    rs = load_sdk()
    if len(rs.context().query_devices()) == 0:
        raise CameraError("no RealSense camera is connected (check the USB 3 cable), or use a recording")
    pipeline, config = rs.pipeline(), rs.config()
    config.enable_stream(rs.stream.depth, 1280, 720, rs.format.z16, 30)
    config.enable_stream(rs.stream.color, 1280, 720, rs.format.rgb8, 30)
    try:
        pipeline.start(config)
    except RuntimeError as exc:
        raise CameraError(f"the camera would not start streaming ({exc})") from None
    try:
        for _ in range(15):  # let auto-exposure settle
            pipeline.wait_for_frames(timeout_ms)
        return _average(rs, pipeline, frames, timeout_ms, rs.align(rs.stream.color))
    finally:
        pipeline.stop()


RECORDINGS = (".bag", ".db3")


def check_capture_file(source, what: str = "capture") -> Path:
    """The path of a capture file that exists and is of a kind we read, or a CameraError that says which is
    wrong. Checked before the SDK is loaded: a missing file is the problem, whatever the SDK's state."""
    path = Path(source)
    if not path.exists():
        raise CameraError(f"{what} {path}: no such file")
    if not path.is_file():
        raise CameraError(f"{what} {path}: is a folder, not a capture file")
    if path.suffix.lower() not in RECORDINGS + (".npz",):
        raise CameraError(f"{what} {path}: not a capture file; give a RealSense recording (.bag, or .db3 from "
                          "SDK 2.59 on) or a .npz with depth_m, color and intrinsics")
    return path


def load_capture(source, frames: int = 5, what: str = "capture") -> Capture:
    """A capture from a .npz, or a recording (.bag/.db3)."""
    path = check_capture_file(source, what)
    if path.suffix.lower() == ".npz":
        return load_npz(path)
    return read_recording(path, frames=frames)
