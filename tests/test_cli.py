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
    for command in ("simulate", "evolve", "compare", "capture", "template", "train", "design", "report", "calibrate"):
        assert command in proc.stdout


def fake_run(folder, n=15, best_trial=1, sheet_in_best=False):
    """A run folder as evolve writes it, for an n-voxel sheet: two trials, config.json beside best.json."""
    from sim import SheetSpec

    folder.mkdir()
    sheet = SheetSpec(diameter_voxels=n).to_dict()
    designs = [{"trial": 0, "error": 0.5, "top": [[0, 2, n - 1, 2]], "bottom": []},
               {"trial": 1, "error": 0.2, "top": [[0, 3, n - 1, n - 4]], "bottom": [[3, 0, 3, n - 1]]}]
    best = {"method": "ga", "best_trial": best_trial, "best_error": 0.2, "evaluations": 8, "designs": designs}
    if sheet_in_best:
        best["sheet"] = sheet
    (folder / "best.json").write_text(json.dumps(best))
    (folder / "config.json").write_text(json.dumps({"method": "ga", "target": "saddle", "sheet": sheet}))
    return folder / "best.json"


def test_commands_take_the_sheet_a_design_was_made_for(tmp_path):
    best = fake_run(tmp_path / "run")
    out = tmp_path / "r.npz"
    proc = run("simulate", str(best), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "sheet: 15 voxels" in proc.stdout and "config.json" in proc.stdout
    assert np.load(out)["heights"].shape == (2, 3, 15, 15)
    for command in (["simulate", str(best)], ["template", str(best), "--out", str(tmp_path / "t.svg")],
                    ["capture", "--live", "--design", str(best), "--out", str(tmp_path / "cap")]):
        proc = run(*command, "--diameter", "50")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert "made for a 15-voxel sheet" in proc.stderr and "--diameter 50 contradicts it" in proc.stderr
    soft = tmp_path / "soft.json"
    soft.write_text(json.dumps({"passive_modulus_pa": 50_000.0}))
    proc = run("simulate", str(best), "--spec", str(soft))
    assert proc.returncode == 2 and "passive_modulus_pa 50000.0 (the design's: 68900.0)" in proc.stderr
    same = tmp_path / "same.json"
    same.write_text(json.dumps({"diameter_voxels": 15}))
    assert run("simulate", str(best), "--spec", str(same), "--diameter", "15").returncode == 0
    # The sheet travels in best.json itself too, without a config.json beside it.
    own = fake_run(tmp_path / "own", n=13, sheet_in_best=True)
    (tmp_path / "own" / "config.json").unlink()
    proc = run("simulate", str(own))
    assert proc.returncode == 0 and "sheet: 13 voxels" in proc.stdout
    # A bare pattern says nothing of its sheet: its endpoints must fit the one it is given.
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"top": [[0, 3, 24, 20]], "bottom": []}))
    proc = run("simulate", str(bare), "--diameter", "15")
    assert proc.returncode == 2 and "off the 15x15 grid" in proc.stderr and "--diameter or --spec" in proc.stderr


def test_template_prints_the_best_trial_and_flags_fibers_that_do_nothing(tmp_path):
    import xml.etree.ElementTree as ET

    best = fake_run(tmp_path / "run")
    svg = tmp_path / "t.svg"
    proc = run("template", str(best), "--out", str(svg))
    assert proc.returncode == 0, proc.stderr
    assert "its best 1 of 2" in proc.stdout and "warning" not in proc.stderr
    root = ET.parse(svg).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    discs = root.findall("s:circle[@class='disc']", ns)
    assert float(discs[0].get("r")) * 2 == np.float64(15 * 2.8)  # the run's 15-voxel disc, not 50
    assert len(root.findall("s:line[@class='fiber']", ns)) == 2  # trial 1's two fibers
    assert run("template", str(best), "--out", str(svg), "--index", "0").returncode == 0
    assert len(ET.parse(svg).getroot().findall("s:line[@class='fiber']", ns)) == 1
    # A policy that learned nothing: ten one-voxel fibers, and one fiber off the disc.
    idle = tmp_path / "idle.json"
    idle.write_text(json.dumps({"top": [[7, 7, 7, 7]] * 5, "bottom": [[7, 7, 7, 7]] * 4 + [[0, 0, 1, 0]]}))
    proc = run("template", str(idle), "--diameter", "15", "--out", str(svg))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert "10 of its 10 fibers do nothing" in proc.stderr
    assert proc.stderr.count("has zero length") == 9 and "bottom fiber 5 [0, 0, 1, 0] misses" in proc.stderr
    # A design with nothing on the disc would print a blank template: refused, and nothing written.
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"top": [[0, 0, 0, 0]], "bottom": []}))
    blank = tmp_path / "blank.svg"
    proc = run("template", str(empty), "--diameter", "15", "--out", str(blank))
    assert proc.returncode == 2 and "has no fiber on the disc" in proc.stderr and "Traceback" not in proc.stderr
    assert not blank.exists()


def test_too_few_max_steps_says_what_to_change(tmp_path):
    design = tmp_path / "d.json"
    design.write_text(json.dumps({"top": [[0, 6, 12, 6]], "bottom": []}))
    for command in (["simulate", str(design), "--diameter", "13"], ["evolve", "--quick", "--out", str(tmp_path / "r")]):
        proc = run(*command, "--max-steps", "100")
        assert proc.returncode == 2 and "Traceback" not in proc.stderr
        assert "--max-steps 100 is too few" in proc.stderr and "give --max-steps 501 or more" in proc.stderr
        assert "ramp_steps" not in proc.stderr  # a setting the command line does not offer
    assert not (tmp_path / "r").exists()
    proc = run("simulate", str(design), "--diameter", "13", "--max-steps", "501")
    assert proc.returncode in (0, 1) and "sheet 0:" in proc.stdout  # runs; settled or not, it says which


def test_every_option_has_help_and_budget_says_per_trial():
    from fibersheet.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = [f"{name} {a.option_strings or a.dest}" for name, p in sub.choices.items()
               for a in p._actions if not a.help]
    assert not missing
    budget = next(a for a in sub.choices["evolve"]._actions if "--budget" in a.option_strings)
    assert "per trial" in budget.help


def test_evolve_budget_is_per_trial_and_the_start_says_how_long(tmp_path):
    out = tmp_path / "run"
    proc = run("evolve", "--diameter", "15", "--population", "4", "--generations", "10", "--trials", "2",
               "--fibers-per-face", "1", "--budget", "10", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "about 20 15-voxel sheets to simulate: typically under a minute on the CPU" in proc.stdout
    evaluations = json.loads((out / "best.json").read_text())["evaluations"]
    assert 10 < evaluations <= 20  # ten per trial, not ten in all


def test_a_budget_sizes_the_memetic_generations_and_is_spent_whole(tmp_path):
    from optim.methods import generations_for, population_for

    # A thirtieth of the budget a generation, 16 to 48 (8 under 240); generations as many as the budget pays for.
    assert [population_for(b) for b in (24, 100, 240, 480, 960, 2400, 10_000)] == [8, 8, 16, 16, 32, 48, 48]
    assert generations_for("memetic", 48, 10_000) == 208 and generations_for("ga", 20, 2400) == 126
    out = tmp_path / "run"
    proc = run("evolve", "--diameter", "15", "--target", "monkey_saddle", "--trials", "1", "--budget", "40",
               "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    search = json.loads((out / "config.json").read_text())["search"]
    assert (search["population"], search["generations"]) == (8, 5)
    assert json.loads((out / "best.json").read_text())["evaluations"] == 40
    # A population the budget cannot size is refused by name, not by a traceback.
    proc = run("evolve", "--diameter", "15", "--population", "0", "--budget", "40", "--out", str(tmp_path / "bad"))
    assert proc.returncode != 0 and "Traceback" not in proc.stderr and "population must be" in proc.stderr


def test_evolve_refuses_a_budget_below_the_first_generation(tmp_path):
    out = tmp_path / "run"
    for budget in ("-5", "3"):
        proc = run("evolve", "--diameter", "15", "--population", "4", "--trials", "2", "--budget", budget,
                   "--out", str(out))
        assert proc.returncode != 0 and "Traceback" not in proc.stderr
        assert "at least the first generation: 4 a trial" in proc.stderr
        assert not out.exists()  # refused before anything is simulated or written


def test_the_papers_protocol_warns_of_hours_on_a_cpu():
    from optim.methods import make_method
    from optim.run import run_estimate
    from sim import SheetSpec

    paper = make_method("ga", fibers_per_face=5, population=20, generations=120, trials=3, seed=0)
    line = run_estimate(paper, SheetSpec(), "cpu", cores=2)
    assert line.startswith("about 6,843 50-voxel sheets") and "hours on the CPU (2 cores)" in line
    assert "--device cuda" in line


def test_the_readme_ppo_snippet_is_about_a_minute_on_a_cpu():
    import math
    import re
    from pathlib import Path

    from optim.run import cpu_seconds

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    envs, diameter = map(int, re.search(r"SB3VecEnv\.make\((\d+), [^)]*diameter=(\d+)\)", text).groups())
    steps = int(re.search(r"n_steps=(\d+)", text).group(1))
    total = int(re.search(r"\.learn\(([\d_]+)\)", text).group(1).replace("_", ""))
    rollout = steps * envs  # SB3 rounds the timesteps up to whole rollouts; an episode is 10 steps, one sheet
    sheets = math.ceil(total / rollout) * rollout // 10
    assert cpu_seconds(sheets, diameter, cores=2) < 90


def test_evolve_shift_sets_the_memetic_face_moves_and_is_checked(tmp_path):
    out = tmp_path / "run"
    proc = run("evolve", "--diameter", "15", "--population", "8", "--generations", "2", "--trials", "1",
               "--fibers-per-face", "2", "--shift", "0.5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "config.json").read_text())["search"]["shift"] == 0.5
    for args, message in ((["--shift", "2"], "shift must be a share of the polish in [0, 1]"),
                          (["--method", "ga", "--shift", "0.5"], "--shift applies to --method memetic only")):
        proc = run("evolve", "--diameter", "15", *args, "--out", str(tmp_path / "bad"))
        assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_evolve_no_swaps_is_the_memetic_search_without_swaps(tmp_path):
    out = tmp_path / "run"
    proc = run("evolve", "--diameter", "15", "--population", "8", "--generations", "4", "--fibers-per-face", "2",
               "--no-swaps", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    search = json.loads((out / "config.json").read_text())["search"]
    assert search["swap"] == 0.0 and search["polish"] == 0.5
    proc = run("evolve", "--method", "ga", "--no-swaps", "--out", str(tmp_path / "ga"))
    assert proc.returncode == 2 and "--no-swaps applies to --method memetic only" in proc.stderr
    assert "Traceback" not in proc.stderr
