"""Bad input of every kind a user can give: each is an error that names it, never a traceback or garbage."""

import json
import pickle

import numpy as np
import pytest

from hardware.calibrate import CalibrationConfig
from hardware.captured import read_capture_dir, write_design, write_marker_heights
from optim.grid import GridError, make_settings
from optim.methods import make_method
from optim.run import RunError, evolve, load_checkpoint, read_config
from sim import RelaxConfig, SheetSpec, hand_saddle
from sim.grid import marker_centres_m
from sim.targets import TargetError, load_target
from tests.test_cli import run

SMALL = ["--diameter", "15", "--population", "4", "--generations", "2", "--fibers-per-face", "1"]


def clean_error(proc, *words):
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stderr.startswith("error: ")
    for w in words:
        assert w in proc.stderr, proc.stderr


def test_a_damaged_run_folder_names_the_damaged_file(tmp_path):
    out = tmp_path / "run"
    proc = run("evolve", *SMALL, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    clean_error(run("report", str(out), "--out", str(tmp_path / "no" / "r.md")), "no folder")
    checkpoint, good = out / "checkpoint.pkl", (out / "checkpoint.pkl").read_bytes()
    for damage, words in ((good[:len(good) // 2], ["checkpoint.pkl is damaged"]), (b"", ["checkpoint.pkl is damaged"]),
                          (pickle.dumps({"a": 1}), ["checkpoint.pkl is not a checkpoint"])):
        checkpoint.write_bytes(damage)
        clean_error(run("evolve", *SMALL, "--out", str(out), "--resume"), *words, "without --resume")
    checkpoint.write_bytes(good)
    (out / "config.json").write_text("{not json")
    clean_error(run("evolve", *SMALL, "--out", str(out), "--resume"), "config.json is damaged")


def test_the_loaders_refuse_what_is_not_theirs(tmp_path):
    path = tmp_path / "checkpoint.pkl"
    path.write_bytes(b"\x80\x05garbage")
    with pytest.raises(RunError, match="is damaged"):
        load_checkpoint(path)
    with pytest.raises(RunError, match="no config.json"):
        read_config(tmp_path)
    (tmp_path / "config.json").write_text("[1, 2]")
    with pytest.raises(RunError, match="not a run's settings"):
        read_config(tmp_path)


def test_outputs_that_cannot_be_written_are_refused_before_the_work(tmp_path):
    design = tmp_path / "d.json"
    design.write_text(json.dumps(hand_saddle(15).to_dict()))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    clean_error(run("evolve", *SMALL, "--out", str(a_file)), str(a_file), "Not a directory")
    clean_error(run("evolve", *SMALL, "--out", str(tmp_path)), "holds other files, not a run")
    clean_error(run("simulate", str(design), "--diameter", "15", "--out", str(tmp_path / "x.txt")), "NAME.npz")
    proc = run("simulate", str(design), "--diameter", "15", "--png", str(tmp_path / "no" / "a.png"))
    clean_error(proc, "no folder")
    assert "sheet 0" not in proc.stdout  # refused before simulating
    clean_error(run("template", str(design), "--diameter", "15", "--out", str(tmp_path)), "is a folder")


def test_a_sheet_that_cannot_settle_is_a_clear_error(tmp_path):
    # The saddle target is its hand design's settled shape: too few steps to settle it is the user's setting.
    clean_error(run("evolve", *SMALL, "--max-steps", "501", "--out", str(tmp_path / "r")), "not settled after 501",
                "--max-steps")
    target = tmp_path / "t.npy"
    x = np.linspace(-1, 1, 15)
    np.save(target, 2e-3 * (x[:, None] ** 2 - x[None, :] ** 2))
    out = tmp_path / "r2"
    method = make_method("memetic", fibers_per_face=1, population=4, generations=2, trials=1)
    with pytest.raises(RunError, match="diverged"):  # every sheet diverges: no design, not an error of inf %
        evolve(out, target, method, SheetSpec(diameter_voxels=15), RelaxConfig(divergence_strain=1e-9),
               progress=False)
    assert json.loads((out / "status.json").read_text())["state"] == "failed"
    assert not (out / "best.json").exists()


def test_bad_targets_specs_and_settings(tmp_path):
    spec = SheetSpec(diameter_voxels=15)
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    with pytest.raises(TargetError, match="not a readable .npy"):
        load_target(str(empty), spec)
    with pytest.raises(TargetError, match="complex"):
        load_target(np.zeros((15, 15), dtype=complex), spec)
    for field, value in (("voxel_size_m", 1e300), ("passive_modulus_pa", 1e-300), ("fiber_modulus_pa", 1e20)):
        with pytest.raises(ValueError, match=f"{field} must lie in"):
            SheetSpec(**{field: value})
    with pytest.raises(GridError, match="listed more than once"):
        make_settings(["saddle"], ["ga", "ga"], 40, 1, spec=spec)
    with pytest.raises(GridError, match="listed more than once"):
        make_settings(["saddle", "saddle"], ["ga"], 40, 1, spec=spec)
    with pytest.raises(ValueError, match="seed must be a non-negative"):
        CalibrationConfig(seed=-1)
    clean_error(run("train", "--seeds", "0", "--out", str(tmp_path / "t")), "--seeds must be a positive")
    clean_error(run("evolve", *SMALL, "--method", "afpo", "--objectives", "length,length", "--out",
                    str(tmp_path / "a")), "named twice")
    for k in ("0", "16"):
        clean_error(run("evolve", *SMALL, "--fibers-per-face", k, "--out", str(tmp_path / "k")),
                    f"--fibers-per-face {k}: a face takes 1 to 15 fibers")
    clean_error(run("train", "--diameter", "15", "--fibers-per-face", "100", "--out", str(tmp_path / "t")),
                "--fibers-per-face 100")
    assert not (tmp_path / "k").exists() and not (tmp_path / "t").exists()
    design = tmp_path / "d.json"
    design.write_text(json.dumps(hand_saddle(15).to_dict()))
    clean_error(run("capture", "--live", "--baseline", "b.npz", "--design", str(design), "--out", str(tmp_path / "c")),
                "without --baseline")


def test_only_an_off_grid_design_is_told_to_name_its_sheet(tmp_path):
    for design, hint in (([1, 2, 3], False), ({"top": [], "bottom": [], "x": 1}, False),
                         ({"top": [[0, 0, 20, 3]], "bottom": []}, True)):
        path = tmp_path / "d.json"
        path.write_text(json.dumps(design))
        proc = run("simulate", str(path), "--diameter", "15")
        clean_error(proc)
        assert ("--diameter or --spec" in proc.stderr) == hint, proc.stderr
    assert "endpoint [20, 3] is off the 15x15 grid" in proc.stderr


def test_marker_heights_far_off_the_sheet_are_refused(tmp_path):
    spec = SheetSpec(diameter_voxels=15)
    write_design(tmp_path, hand_saddle(15), spec)
    heights = np.zeros(len(marker_centres_m(15, spec.voxel_size_m)))
    heights[2] = 1e300
    write_marker_heights(tmp_path, heights)
    with pytest.raises(ValueError, match="marker 2 is 1e[+]300 m from the sheet's plane"):
        read_capture_dir(tmp_path)
