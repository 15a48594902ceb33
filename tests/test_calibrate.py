"""fibersheet calibrate: synthetic captures of known designs on a perturbed sheet (growth 0.24 instead of
0.30, fibers half as stiff), marker noise at the D415's level, resting tilts; then the fit, its
uncertainty, the directions the markers cannot see, resume, bad input, and one sheet through the real
RealSense SDK from recordings to calibration. 25-voxel sheets and small CMA-ES budgets throughout."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from fibersheet.cli import main
from hardware import identify
from hardware.calibrate import CalibrationConfig, calibrate, planned_sheets
from hardware.calibration_problem import Problem
from hardware.captured import read_capture_dir, write_design, write_marker_heights
from hardware.run_folder import RunFolder
from hardware.sheet_params import make_parameters
from hardware.synthetic import calibration_designs, measured_markers
from sim import RelaxConfig, SheetSpec, hand_saddle, simulate
from sim.grid import marker_centres_m
from sim.metrics import marker_heights, transfer_error
from sim.spec import load_spec

SPEC = SheetSpec(diameter_voxels=25)  # what the designs were made for: the simulator's default sheet
TRUE = replace(SPEC, active_growth=0.24, fiber_modulus_pa=4.5e6)
# Per marker, metres: hardware.synthetic's D415 frames give 0.09-0.11 mm RMS after capture (peaks 0.2-0.25 mm).
NOISE_M = 1e-4
XY = marker_centres_m(25, SPEC.voxel_size_m)


DESIGNS = calibration_designs(25)
FITTED, HELD_OUT = ("saddle", "stripes", "crossed"), ("asymmetric",)


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """Capture folders as fibersheet capture writes them (design.json with the default sheet, markers.json),
    of the designs simulated on the true sheet; and each one's true marker heights."""
    root = tmp_path_factory.mktemp("captures")
    truth = simulate(list(DESIGNS.values()), spec=TRUE)
    rng = np.random.default_rng(11)
    folders, true = {}, {}
    for k, (name, design) in enumerate(DESIGNS.items()):
        folder = root / name
        folder.mkdir()
        write_design(folder, design, SPEC)
        true[name] = marker_heights(truth.top[k])
        write_marker_heights(folder, measured_markers(true[name], 25, SPEC.voxel_size_m, noise_m=NOISE_M, rng=rng))
        folders[name] = folder
    return folders, true


@pytest.fixture(scope="module")
def calibrated(captured, tmp_path_factory):
    folders, _ = captured
    out = tmp_path_factory.mktemp("calibration") / "run"
    config = CalibrationConfig(population=6, generations=2, polish_steps=2)
    summary = calibrate(out, [folders[n] for n in FITTED], [folders[n] for n in HELD_OUT],
                        fit=("active_growth", "fiber_modulus_pa"), config=config, progress=False)
    return out, summary, config


def floor(captured, names):
    """The transfer errors of the true sheet itself: what the marker noise alone costs."""
    folders, true = captured
    real = np.stack([read_capture_dir(folders[n]).heights_m for n in names])
    return identify.transfer_errors(np.stack([true[n] for n in names]), real, XY)


def test_calibrate_recovers_the_growth_with_its_uncertainty(calibrated):
    _, summary, _ = calibrated
    growth, fiber = summary["fitted"]["active_growth"], summary["fitted"]["fiber_modulus_pa"]
    assert growth["identifiable"] and fiber["identifiable"]
    assert abs(growth["value"] - 0.24) < 0.03 * 0.24
    # The uncertainty is an honest one: the truth lies within 3 sigma, and a sigma is not the whole bounds.
    for entry, truth in ((growth, 0.24), (fiber, 4.5e6)):
        assert 0 < entry["uncertainty"] and abs(entry["value"] - truth) < 3 * entry["uncertainty"]
        assert entry["interval_1sigma"][0] < entry["value"] < entry["interval_1sigma"][1]
    assert growth["relative_uncertainty"] < 0.03 and fiber["relative_uncertainty"] < 0.5
    assert summary["not_identifiable"] == [] and summary["determined_combinations"] == []


def test_calibrate_brings_the_transfer_error_to_the_noise_floor(calibrated, captured):
    _, summary, _ = calibrated
    fitted_floor, held_floor = floor(captured, FITTED).mean(), floor(captured, HELD_OUT).mean()
    errors = summary["transfer_error"]
    assert errors["fitted"]["before"] > 2.5 * fitted_floor
    assert errors["fitted"]["after"] <= 1.05 * fitted_floor
    # The held-out capture was never seen by the fit, and its error falls too, near its own floor.
    assert errors["held_out"]["before"] > 2 * held_floor
    assert errors["held_out"]["after"] < 1.25 * held_floor
    roles = [c["role"] for c in summary["captures"]]
    assert roles == ["fitted"] * 3 + ["held-out"]
    assert all(c["transfer_error_after"] < c["transfer_error_before"] for c in summary["captures"])


def test_the_run_folder_holds_the_calibrated_sheet_and_the_plots(calibrated):
    out, summary, config = calibrated
    spec = load_spec(out / "spec.json")  # what --spec reads on simulate, evolve, compare, capture and the env
    assert spec.active_growth == pytest.approx(summary["fitted"]["active_growth"]["value"])
    assert spec.fiber_modulus_pa == pytest.approx(summary["fitted"]["fiber_modulus_pa"]["value"])
    assert spec.diameter_voxels == 25 and spec.passive_modulus_pa == SPEC.passive_modulus_pa
    assert json.loads((out / "calibration.json").read_text()) == json.loads(json.dumps(summary))
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    # Every simulated sheet is counted: the start on all 4 captures, 6 candidates x 2 generations x 3 captures,
    # the Jacobian (2 x 3), the chord steps (<= 2 x 3) and the held-out capture at the calibrated sheet.
    checked = 2 * 3 * len(summary["null_checks"])  # a step each way along a direction the markers may not see
    assert 4 + 36 + 6 + 1 <= summary["sheets_simulated"] <= planned_sheets(config, 2, 3, 1) + checked
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["errors.png", "heights_0_saddle.png", "heights_1_stripes.png", "heights_2_crossed.png",
                    "heights_3_asymmetric.png", "search.png"]
    assert all((out / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)


def test_transfer_errors_are_captures_own(captured):
    """Calibrate's batched Eq. 2 is capture's: remove_tilt, then sim.metrics.transfer_error."""
    from hardware.register import remove_tilt

    rng = np.random.default_rng(0)
    top = rng.normal(scale=0.003, size=(25, 25))
    real = read_capture_dir(captured[0]["stripes"]).heights_m
    expected = transfer_error(top, remove_tilt(real, marker_heights(top), XY))
    assert identify.transfer_errors(marker_heights(top)[None], real[None], XY)[0] == pytest.approx(expected, rel=1e-12)


def test_the_linear_program_and_the_combinations():
    rng = np.random.default_rng(1)
    design = rng.normal(size=(30, 2))
    z = identify.l1_fit(design @ np.array([0.3, -0.7]), design, np.ones(30), np.eye(2), [-1, -1], [1, 1])
    assert z == pytest.approx([0.3, -0.7], abs=1e-9)
    z = identify.l1_fit(design @ np.array([0.3, -0.7]), design, np.ones(30), np.eye(2), [-1, -0.5], [1, 1])
    assert z[1] == pytest.approx(-0.5)  # a bound holds
    null = np.array([[1, 1, 1, 0], [0, 0, 0, 1.0]]).T / [np.sqrt(3), 1]
    pivots, combos = identify.determined_combinations(null)
    assert pivots == [0, 3]
    assert combos[1] == pytest.approx([-1, 1, 0, 0]) and combos[2] == pytest.approx([-1, 0, 1, 0])


def test_a_fitted_voxel_size_is_the_shape_scaled(captured):
    """Without gravity the equilibrium is scale-free, so calibrate simulates a fitted voxel size at the
    starting one and scales the heights (all candidates on one grid): checked against a direct simulation."""
    folders, _ = captured
    cap = read_capture_dir(folders["asymmetric"])
    params = make_parameters(["voxel_size_m"], SPEC)
    problem = Problem([cap], [], params, SPEC, RelaxConfig(), "cpu")
    scaled = problem.simulate([np.log([0.0035])], "fitted")[0, 0]
    direct = marker_heights(simulate(cap.pattern, spec=replace(SPEC, voxel_size_m=0.0035)).top[0])
    assert np.abs(scaled - direct).max() < 1e-3 * np.abs(direct).max()


def test_the_modulus_scale_and_the_density_are_reported_not_identifiable(captured, tmp_path):
    folders, _ = captured
    fit = ("passive_modulus_pa", "active_modulus_pa", "fiber_modulus_pa", "density_kg_m3")
    summary = calibrate(tmp_path / "run", [folders["saddle"]], fit=fit, progress=False,
                        config=CalibrationConfig(population=4, generations=1, polish_steps=1, bootstrap=40))
    assert all(not summary["fitted"][n]["identifiable"] and summary["fitted"][n]["value"] is None for n in fit)
    assert {u["parameter"] for u in summary["not_identifiable"]} == set(fit)
    assert "no effect" in summary["fitted"]["density_kg_m3"]["reason"]
    assert "combinations" in summary["fitted"]["passive_modulus_pa"]["reason"]
    assert sum(c["null"] for c in summary["null_checks"]) == 2
    combos = {c["combination"]: c for c in summary["determined_combinations"]}
    assert set(combos) == {"active_modulus_pa / passive_modulus_pa", "fiber_modulus_pa / passive_modulus_pa"}
    spec = load_spec(tmp_path / "run" / "spec.json")
    # The first of the moduli keeps its starting value, the others hold the ratios the markers determine.
    assert spec.passive_modulus_pa == pytest.approx(SPEC.passive_modulus_pa, rel=1e-9)
    assert spec.density_kg_m3 == pytest.approx(1000.0, rel=1e-9)
    for name in ("active_modulus_pa", "fiber_modulus_pa"):
        c = combos[f"{name} / passive_modulus_pa"]
        assert getattr(spec, name) / spec.passive_modulus_pa == pytest.approx(c["value"])
        assert 0 < c["uncertainty"] < np.inf and c["interval_1sigma"][0] < c["value"] < c["interval_1sigma"][1]
    assert summary["transfer_error"]["fitted"]["after"] <= summary["transfer_error"]["fitted"]["before"]


def test_a_killed_calibration_resumes_to_the_uninterrupted_result(captured, tmp_path, monkeypatch):
    folders, _ = captured
    run = ["calibrate", str(folders["stripes"]), "--fit", "active_growth", "--population", "2",
           "--generations", "2", "--seed", "3"]
    assert main(run + ["--out", str(tmp_path / "whole")]) == 0
    save = RunFolder.save

    def killed_after_the_first_checkpoint(self, state):
        save(self, state)
        raise KeyboardInterrupt

    monkeypatch.setattr(RunFolder, "save", killed_after_the_first_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        main(run + ["--out", str(tmp_path / "killed")])
    monkeypatch.undo()
    assert json.loads((tmp_path / "killed" / "status.json").read_text())["state"] == "running"
    assert main(run + ["--out", str(tmp_path / "killed"), "--resume"]) == 0
    for name in ("calibration.json", "spec.json", "history.json"):
        assert (tmp_path / "killed" / name).read_text() == (tmp_path / "whole" / name).read_text()
    assert main(run + ["--out", str(tmp_path / "whole")]) == 2  # a folder that holds a run is not overwritten


def test_bad_input_is_a_clear_error(captured, tmp_path, capsys):
    folders, _ = captured
    good = str(folders["saddle"])
    no_design, no_markers = tmp_path / "no_design", tmp_path / "no_markers"
    no_design.mkdir()
    no_markers.mkdir()
    write_marker_heights(no_design, np.zeros(20))
    write_design(no_markers, hand_saddle(25), SPEC)
    out = ["--out", str(tmp_path / "out")]
    cases = [
        ([str(no_design), "--fit", "active_growth"], "no design.json"),
        ([str(no_markers), "--fit", "active_growth"], "no markers.json"),
        ([good, "--fit", "growth"], "unknown sheet parameter 'growth'"),
        ([good, "--fit", "diameter_voxels"], "diameter_voxels cannot be fitted"),
        ([good, "--fit", "active_growth", "--bounds", "active_growth=0.4:0.6"],
         "exclude the starting value 0.3"),
        ([good, "--fit", "active_growth", "--bounds", "fiber_modulus_pa=1:2"], "which --fit does not name"),
        ([good, "--fit", "active_growth", "--holdout", good], "both fitted and held out"),
        ([good, "--fit", "active_growth", "--resume"], "nothing to resume"),
        # Too few steps for any sheet to settle stands for a design that diverges everywhere: the same check.
        ([good, "--fit", "active_growth", "--population", "2", "--max-steps", "501"],
         "did not settle on any of the 3 sheets tried"),
    ]
    for args, message in cases:
        assert main(["calibrate", *args, *out]) == 2, message
        err = capsys.readouterr().err
        assert message in err and err.startswith("error: ") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()  # nothing was written for any of them
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "calibrate", str(tmp_path / "nowhere"), "--fit",
                           "active_growth", *out], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "no such capture folder" in proc.stderr and "Traceback" not in proc.stderr


def test_from_recordings_to_calibration_through_the_realsense_sdk(rs, tmp_path):
    """A sheet that grows 0.26 where its design assumed 0.30, recorded through the SDK's software device,
    captured by fibersheet capture (which now copies the design into its folder), then calibrated."""
    from hardware.pipeline import run_capture
    from hardware.synthetic import record, render

    truth = simulate(hand_saddle(25), spec=replace(SPEC, active_growth=0.26)).top[0]
    flat = np.where(np.isfinite(truth), 0.0, np.nan)
    rng = np.random.default_rng(5)
    pose = dict(tilt_deg=(8.0, -5.0), yaw_deg=30.0)
    base = record(tmp_path / "base.db3", [render(flat, SPEC.voxel_size_m, rng=rng, **pose) for _ in range(3)])
    infl = record(tmp_path / "infl.db3", [render(truth, SPEC.voxel_size_m, rng=rng, in_plane_scale=1.04, **pose)
                                          for _ in range(3)])
    design = tmp_path / "design.json"
    design.write_text(json.dumps({**hand_saddle(25).to_dict(), "sheet": SPEC.to_dict()}))
    report = run_capture(tmp_path / "capture", design, base, infl)
    cap = read_capture_dir(tmp_path / "capture")
    assert cap.pattern == hand_saddle(25) and cap.sheet == SPEC
    assert np.abs(cap.heights_m - marker_heights(truth)).max() < 0.0008
    summary = calibrate(tmp_path / "run", [tmp_path / "capture"], fit=("active_growth",), progress=False,
                        config=CalibrationConfig(population=4, generations=1, polish_steps=2, bootstrap=50))
    entry = summary["captures"][0]
    assert entry["transfer_error_before"] == pytest.approx(report["transfer_error"], rel=1e-9)
    assert abs(summary["fitted"]["active_growth"]["value"] - 0.26) < 0.05 * 0.26
    assert entry["transfer_error_after"] < 0.5 * entry["transfer_error_before"]


def test_a_capture_folder_holds_the_design_it_measured(tmp_path):
    """Without the SDK too (.npz captures): design.json is the chosen design of the file, with its sheet."""
    from hardware.pipeline import run_capture
    from hardware.synthetic import render

    design = DESIGNS["stripes"]
    truth = simulate(design, spec=SPEC).top[0]
    flat = np.where(np.isfinite(truth), 0.0, np.nan)
    for name, top in (("base", flat), ("infl", truth)):
        render(top, SPEC.voxel_size_m, noise_m=0.0, tilt_deg=(6.0, 4.0)).save_npz(tmp_path / f"{name}.npz")
    best = tmp_path / "best.json"  # a run's best.json: two trials, the second the best
    best.write_text(json.dumps({"best_trial": 1, "sheet": SPEC.to_dict(),
                                "designs": [DESIGNS["saddle"].to_dict(), design.to_dict()]}))
    run_capture(tmp_path / "capture", best, tmp_path / "base.npz", tmp_path / "infl.npz")
    cap = read_capture_dir(tmp_path / "capture")
    assert cap.pattern == design and cap.sheet == SPEC
    assert json.loads((tmp_path / "capture" / "design.json").read_text())["name"] == "best.json design 1"
    assert np.abs(cap.heights_m - marker_heights(truth)).max() < 0.0008
