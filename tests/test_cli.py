"""The fibersheet command, run as a user runs it."""

import json
import subprocess
import sys

import numpy as np

from sim import hand_saddle


def run(*args):
    return subprocess.run([sys.executable, "-m", "fibersheet", *args], capture_output=True, text=True, timeout=600)


def test_simulate_a_batch_writes_npz_and_png(tmp_path):
    design = tmp_path / "designs.json"
    design.write_text(json.dumps([hand_saddle(25).to_dict(), {"top": [[0, 3, 24, 20]], "bottom": []}]))
    out, png = tmp_path / "result.npz", tmp_path / "result.png"
    proc = run("simulate", str(design), "--diameter", "25", "--out", str(out), "--png", str(png))
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("sheet ")]
    assert len(lines) == 2 and all("settled in" in ln for ln in lines)
    data = np.load(out)
    assert data["heights"].shape == (2, 3, 25, 25)
    for key in ("converged", "diverged", "steps", "residual"):
        assert data[key].shape == (2,)
    assert data["converged"].all()
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_bad_design_is_a_clear_error_not_a_traceback(tmp_path):
    design = tmp_path / "bad.json"
    design.write_text(json.dumps({"top": [[0, 0, 60, 0]], "bottom": []}))
    proc = run("simulate", str(design))
    assert proc.returncode == 2
    assert "top fiber 0" in proc.stderr and "off the 50x50 grid" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = run("simulate", str(tmp_path / "missing.json"))
    assert proc.returncode == 2 and "no such file" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_gpu_is_a_clear_error_and_otherwise_never_mentioned(tmp_path):
    import warp as wp

    design = tmp_path / "d.json"
    design.write_text(json.dumps({"top": [[0, 6, 12, 6]], "bottom": []}))
    proc = run("simulate", str(design), "--diameter", "13")
    assert proc.returncode == 0, proc.stderr
    # Warp's "Could not find or load the NVIDIA CUDA driver" is noise where nobody asked for a GPU.
    assert "CUDA" not in proc.stdout + proc.stderr and "warning" not in proc.stderr.lower()
    if wp.is_cuda_available():
        return
    proc = run("simulate", str(design), "--diameter", "13", "--device", "cuda")
    assert proc.returncode != 0 and "no CUDA device" in proc.stderr and "Traceback" not in proc.stderr
    from sim.devices import cuda_driver_loadable

    if not cuda_driver_loadable():
        assert "could not find or load the NVIDIA CUDA driver" in proc.stderr


def test_python_m_fibersheet_is_the_command():
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "--help"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "usage: fibersheet" in proc.stdout
    for command in ("simulate", "evolve", "compare", "capture", "template", "train", "design", "report"):
        assert command in proc.stdout
