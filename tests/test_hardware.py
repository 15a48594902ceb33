"""Capture through the real RealSense SDK (software_device -> recording -> playback), markers, transfer
error, and the fabrication template. No camera is attached: frames are rendered from a simulated sheet.

Only the tests that take the ``rs`` fixture (tests/conftest.py) need the SDK; the rest (markers,
registration, the .npz path, the transfer error, the template) run without it."""

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hardware.capture import CameraError, Capture, load_capture, read_recording
from hardware.markers import find_markers
from hardware.register import MarkerError, measure_heights
from hardware.synthetic import record, render
from sim import SheetSpec, hand_saddle
from sim.metrics import marker_heights
from sim.targets import saddle

SPEC = SheetSpec()
POSE = dict(tilt_deg=(9.0, -6.0), yaw_deg=25.0)  # a camera that looks at the sheet at an angle
HEIGHT_TOLERANCE_M = 0.0008  # per marker, against 1 mm depth steps and 0.5 mm noise (three frames averaged)


@pytest.fixture(scope="module")
def sheet():
    """Known truth: the hand saddle's simulated top heights."""
    return saddle(SPEC)


@pytest.fixture(scope="module")
def recordings(rs, tmp_path_factory, sheet):
    folder = tmp_path_factory.mktemp("rec")
    rng = np.random.default_rng(7)
    flat = np.where(np.isfinite(sheet), 0.0, np.nan)
    base = record(folder / "base.db3", [render(flat, SPEC.voxel_size_m, rng=rng, **POSE) for _ in range(3)])
    infl = record(folder / "infl.db3", [render(sheet, SPEC.voxel_size_m, rng=rng, in_plane_scale=1.04, **POSE)
                                        for _ in range(3)])
    return base, infl


def test_sdk_round_trip_recovers_marker_heights(recordings, sheet):
    base, infl = (read_recording(p) for p in recordings)
    assert base.depth_m.shape == (720, 1280) and base.color.shape == (720, 1280, 3)
    b, i = find_markers(base), find_markers(infl)
    assert len(b) == 20 and len(i) == 20
    heights = measure_heights(b, i, SPEC.diameter_voxels, SPEC.voxel_size_m)
    truth = marker_heights(sheet)
    assert np.abs(heights.heights_m - truth).max() < HEIGHT_TOLERANCE_M
    assert heights.inflated_fit.scale == pytest.approx(1.04, abs=0.01)  # the in-plane growth is fitted


def test_capture_cli_gives_a_small_transfer_error_against_the_true_design(recordings, tmp_path):
    design = tmp_path / "design.json"
    design.write_text(json.dumps(hand_saddle().to_dict()))
    out = tmp_path / "capture"
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "capture", "--baseline", str(recordings[0]),
                           "--inflated", str(recordings[1]), "--design", str(design), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    transfer = json.loads((out / "transfer.json").read_text())
    assert transfer["transfer_error"] < 0.03 and len(transfer["markers"]) == 20
    markers = json.loads((out / "markers.json").read_text())["markers"]
    assert len(markers) == 20 and all(len(m["inflated_point_m"]) == 3 for m in markers)
    for png in ("markers.png", "heights.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def npz(tmp_path, capture: Capture, name):
    path = tmp_path / f"{name}.npz"
    capture.save_npz(path)
    return path


def test_npz_path_and_a_tilted_sheet(tmp_path, sheet):
    flat = np.where(np.isfinite(sheet), 0.0, np.nan)
    steep = dict(tilt_deg=(20.0, 12.0), yaw_deg=-70.0)
    base = load_capture(npz(tmp_path, render(flat, SPEC.voxel_size_m, noise_m=0.0, **steep), "b"))
    infl = load_capture(npz(tmp_path, render(sheet, SPEC.voxel_size_m, noise_m=0.0, **steep), "i"))
    heights = measure_heights(find_markers(base), find_markers(infl), 50, SPEC.voxel_size_m)
    assert np.abs(heights.heights_m - marker_heights(sheet)).max() < HEIGHT_TOLERANCE_M


def test_a_missing_marker_is_named(sheet):
    flat = np.where(np.isfinite(sheet), 0.0, np.nan)
    base = render(flat, SPEC.voxel_size_m, noise_m=0.0, **POSE)
    infl = render(sheet, SPEC.voxel_size_m, noise_m=0.0, **POSE)
    blobs = find_markers(infl)
    # Drop the blob nearest to the image position of one marker: as if paint had worn off.
    gone = blobs.pop(5)
    with pytest.raises(MarkerError, match=r"inflated capture: 1 of 20 markers not found: marker \d+ \(expected at"):
        measure_heights(find_markers(base), blobs, 50, SPEC.voxel_size_m)
    assert gone.area_px > 0


def test_an_extra_green_blob_is_reported_and_ignored(sheet):
    flat = np.where(np.isfinite(sheet), 0.0, np.nan)
    base = render(flat, SPEC.voxel_size_m, noise_m=0.0, **POSE)
    infl = render(sheet, SPEC.voxel_size_m, noise_m=0.0, extra_blob=(0.012, -0.035, 0.004), **POSE)
    with pytest.warns(UserWarning, match="1 green blob\\(s\\) match no marker and were ignored: pixel"):
        heights = measure_heights(find_markers(base), find_markers(infl), 50, SPEC.voxel_size_m)
    assert np.abs(heights.heights_m - marker_heights(sheet)).max() < HEIGHT_TOLERANCE_M


def test_implausible_blobs_are_dropped(sheet):
    cap = render(np.where(np.isfinite(sheet), 0.0, np.nan), SPEC.voxel_size_m, noise_m=0.0, **POSE)
    cap.color[10:14, 10:14] = (40, 190, 60)  # a 4-pixel speck on the table
    cap.color[600:700, 100:300] = (40, 190, 60)  # a large green object
    with pytest.warns(UserWarning, match="implausible size"):
        blobs = find_markers(cap)
    assert len(blobs) == 20


def test_bad_captures_are_clear_errors(tmp_path):
    with pytest.raises(CameraError, match="no such recording"):
        read_recording(tmp_path / "missing.bag")
    with pytest.raises(CameraError, match="not a capture .npz"):
        (tmp_path / "x.npz").write_bytes(b"junk")
        load_capture(tmp_path / "x.npz")


def test_bad_recordings_and_no_camera_are_clear_errors(rs, tmp_path):
    corrupt = tmp_path / "corrupt.bag"
    corrupt.write_bytes(b"\x00" * 4096)
    with pytest.raises(CameraError, match="cannot play this recording"):
        read_recording(corrupt)
    from hardware.capture import capture_live

    if len(rs.context().query_devices()) == 0:
        with pytest.raises(CameraError, match="no RealSense camera is connected"):
            capture_live()


def test_cli_without_the_sdk_says_so(tmp_path):
    """Block the pyrealsense2 import in a subprocess, as on a machine without the hardware extra."""
    design = tmp_path / "d.json"
    design.write_text(json.dumps(hand_saddle().to_dict()))
    code = ("import sys; sys.modules['pyrealsense2'] = None; from fibersheet.cli import main; "
            f"sys.exit(main(['capture', '--live', '--design', {str(design)!r}, '--out', {str(tmp_path / 'o')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "RealSense SDK is not installed" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "capture", "--baseline", str(tmp_path / "no.bag"),
                           "--inflated", str(tmp_path / "no.bag"), "--design", str(design),
                           "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "baseline" in proc.stderr and "no such file" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_with_an_sdk_that_cannot_load_says_how_to_fix_it(tmp_path):
    """A pyrealsense2 that fails as it does without the system's libusb, shadowing the real one."""
    fake = tmp_path / "fake" / "pyrealsense2"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        'raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")\n')
    design = tmp_path / "d.json"
    design.write_text(json.dumps(hand_saddle().to_dict()))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(fake.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "capture", "--live", "--design", str(design),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "installed but cannot load" in proc.stderr and "libusb-1.0.so.0" in proc.stderr
    assert "apt-get install libusb-1.0-0" in proc.stderr
    # With that SDK, a missing recording is still the problem to report, and the SDK is not mentioned.
    real = tmp_path / "real.npz"
    real.write_bytes(b"")
    for base, infl, word in (("nothere.bag", str(real), "baseline"), (str(real), "nothere.db3", "inflated")):
        proc = subprocess.run([sys.executable, "-m", "fibersheet", "capture", "--baseline", base, "--inflated", infl,
                               "--design", str(design), "--out", str(tmp_path / "o")], capture_output=True,
                              text=True, timeout=300, env=env, cwd=tmp_path)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert f"{word} nothere" in proc.stderr and "no such file" in proc.stderr and "SDK" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "capture", "--baseline", str(design), "--inflated",
                           str(real), "--design", str(design), "--out", str(tmp_path / "o")], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 2 and "not a capture file" in proc.stderr and "not installed" not in proc.stderr


def test_template_svg_is_1_to_1(tmp_path):
    from hardware.template import write_svg

    pattern = hand_saddle()
    pattern = type(pattern)(top=pattern.top + ((0, 0, 2, 0),), bottom=pattern.bottom + ((5, 10, 40, 30),))
    path = tmp_path / "t.svg"
    write_svg(path, pattern)
    root = ET.parse(path).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    assert root.get("width").endswith("mm")
    view = [float(v) for v in root.get("viewBox").split()]
    assert float(root.get("width")[:-2]) == pytest.approx(view[2])  # 1 user unit = 1 mm
    discs = root.findall("s:circle[@class='disc']", ns)
    assert len(discs) == 2 and all(float(d.get("r")) * 2 == pytest.approx(140.0) for d in discs)
    assert len(root.findall("s:circle[@class='marker']", ns)) == 20
    fibers = root.findall("s:line[@class='fiber']", ns)
    assert len(fibers) == 7  # the corner fiber (0,0)-(2,0) misses the disc and is listed as skipped
    assert "top fiber 4" in ET.tostring(root, encoding="unicode")
    diagonal = [f for f in fibers if f.get("data-face") == "bottom" and f.get("data-number") == "4"][0]
    expected = np.hypot(35, 20) * 2.8 + 2.8  # centre to centre, plus half a voxel at each end
    drawn = np.hypot(float(diagonal.get("x2")) - float(diagonal.get("x1")),
                     float(diagonal.get("y2")) - float(diagonal.get("y1")))
    assert drawn == pytest.approx(expected, abs=0.01)
    assert float(diagonal.get("data-length-mm")) == pytest.approx(expected, abs=0.05)
    row = [f for f in fibers if f.get("data-face") == "top" and f.get("data-number") == "2"][0]
    length = float(row.get("data-length-mm"))
    assert length == pytest.approx(2 * np.sqrt(70**2 - 0.7**2), abs=0.1)  # clipped to the disc's edge
    bar = root.find("s:line[@class='scale-bar']", ns)
    assert float(bar.get("x2")) - float(bar.get("x1")) == pytest.approx(10.0)


def pdf_text(path) -> str:
    """The text a matplotlib PDF shows (written uncompressed), its kerned pieces joined."""
    import re

    raw = path.read_bytes()
    out = []
    for block in re.findall(rb"\[(.*?)\]\s*TJ", raw, re.S):
        pieces = re.findall(rb"\(((?:\\.|[^\\)])*)\)", block)
        out.append(b"".join(re.sub(rb"\\(.)", rb"\1", p) for p in pieces).decode("latin-1"))
    return "\n".join(out)


def test_template_pdf_carries_the_scale_note_and_the_skipped_fibers(tmp_path):
    import matplotlib

    from hardware.template import write_pdf

    pattern = hand_saddle(25)
    pattern = type(pattern)(top=pattern.top + ((0, 0, 1, 0),), bottom=pattern.bottom)
    path = tmp_path / "t.pdf"
    with matplotlib.rc_context({"pdf.compression": 0}):
        write_pdf(path, pattern, SheetSpec(diameter_voxels=25))
    text = pdf_text(path)
    assert "10 mm (check the print scale; disc 70 mm across)" in text
    # (the PDF draws "fi" as one ligature glyph)
    assert "not on the sheet, skip: top" in text and text.rstrip().endswith("ber 4")
