"""The paper's GA: operators, determinism, trial independence, checkpoint/resume, the CLI run folder."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from optim.evaluate import Evaluator, genome_to_pattern
from optim.ga import GAConfig, evaluate_new, mutate, start, step, tournament
from sim import SheetSpec, simulate
from sim.metrics import simulation_error
from sim.targets import saddle

TINY = SheetSpec(diameter_voxels=15)


@pytest.fixture(scope="module")
def evaluator():
    return Evaluator(saddle(TINY), TINY)


def test_mutation_changes_exactly_one_endpoint_on_the_grid():
    rng = np.random.default_rng(0)
    genome = rng.integers(0, 50, size=(2, 5, 4))
    changed = 0
    for _ in range(200):
        child = mutate(rng, genome, 50)
        diff = (child != genome).reshape(2, 5, 2, 2).any(axis=-1)  # per endpoint
        assert diff.sum() <= 1  # a redraw may land on the same point
        changed += diff.sum()
        assert child.min() >= 0 and child.max() < 50
    assert changed > 190


def test_tournament_picks_the_better_of_two():
    errors = np.array([0.5, 0.1, 0.9, 0.3])
    rng = np.random.default_rng(3)
    for _ in range(100):
        state = rng.bit_generator.state
        rng.bit_generator.state = state
        draw = np.random.default_rng()
        draw.bit_generator.state = state
        a, b = draw.integers(0, 4, size=2)
        assert tournament(rng, errors) == (a if errors[a] <= errors[b] else b)


def test_elite_survives_unchanged_and_best_never_worsens(evaluator):
    state = start(GAConfig(fibers_per_face=2, population=5, generations=4, trials=2, seed=1), evaluator)
    best = state.errors.min(axis=1)
    for _ in range(3):
        elite_genomes = [p[np.argmin(e)].copy() for p, e in zip(state.population, state.errors)]
        before = state.evaluations
        state = step(state, evaluator)
        for t in range(2):
            assert (state.population[t, 0] == elite_genomes[t]).all()
        assert (state.errors.min(axis=1) <= best).all()
        best = state.errors.min(axis=1)
        assert state.evaluations - before <= 2 * 4  # the elites are not simulated again


def test_errors_are_the_simulators(evaluator):
    state = start(GAConfig(fibers_per_face=2, population=3, generations=1, seed=5), evaluator)
    genome = state.population[0, 1]
    direct = simulate(genome_to_pattern(genome), spec=TINY)
    assert state.errors[0, 1] == pytest.approx(simulation_error(direct.top[0], evaluator.target))


def test_memo_keeps_errors_and_a_repeat_gets_its_own_top(evaluator):
    """A genome seen before is not counted again; its top comes from the known tops, or is simulated again."""
    rng = np.random.default_rng(4)
    genomes = np.stack([np.sort(rng.integers(0, 15, size=(2, 2, 4)), axis=-1) for _ in range(3)])[None]
    memo = [{}]
    errors, tops, new = evaluate_new(memo, genomes, evaluator, 15, known=[{}])
    assert new == 3 and all(isinstance(v, float) for v in memo[0].values())
    again, again_tops, new = evaluate_new(memo, genomes[:, ::-1], evaluator, 15, known=[{}])
    assert new == 0
    np.testing.assert_array_equal(again, errors[:, ::-1])
    np.testing.assert_array_equal(again_tops, tops[:, ::-1])
    _, unknown, _ = evaluate_new(memo, genomes, evaluator, 15)
    assert np.isnan(unknown).all()


def test_fibers_off_the_disc_are_inert(evaluator):
    """A fiber whose pixels all miss the disc stays in the genome and changes nothing."""
    with_corner = np.array([[[0, 7, 14, 7], [0, 0, 1, 0]], [[7, 0, 7, 14], [14, 14, 14, 13]]])
    without = np.array([[[0, 7, 14, 7]], [[7, 0, 7, 14]]])
    a, b = evaluator(with_corner[None]), evaluator(without[None])
    assert a.errors[0] == b.errors[0]
    np.testing.assert_array_equal(a.tops[0], b.tops[0])


def test_same_seed_same_history_and_trials_are_independent(evaluator):
    cfg = dict(fibers_per_face=2, population=4, generations=3, seed=11)

    def run(trials, first_trial=0):
        state = start(GAConfig(trials=trials, first_trial=first_trial, **cfg), evaluator)
        while state.generation + 1 < 3:
            state = step(state, evaluator)
        return state

    one, again, three = run(1), run(1), run(3)
    assert one.history == again.history
    np.testing.assert_array_equal(one.population[0], three.population[0])
    np.testing.assert_array_equal(one.errors[0], three.errors[0])
    assert not (three.population[1] == three.population[0]).all()
    # Trial 2 alone (as compare --ray runs a seed) is trial 2 of the three.
    last = run(1, first_trial=2)
    np.testing.assert_array_equal(last.population[0], three.population[2])
    np.testing.assert_array_equal(last.errors[0], three.errors[2])


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="population must be a positive integer"):
        GAConfig(population=0)
    with pytest.raises(ValueError, match="fibers_per_face must be a positive integer"):
        GAConfig(fibers_per_face=0)
    with pytest.raises(ValueError, match="population must be at least 2"):
        GAConfig(population=1)


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "fibersheet", *args], capture_output=True, text=True, timeout=900,
                          **kw)


SMALL_RUN = ["evolve", "--diameter", "15", "--population", "5", "--generations", "10", "--trials", "2",
             "--fibers-per-face", "2", "--seed", "4"]


@pytest.mark.parametrize("method", ["ga", "cmaes", "memetic"])
def test_kill_and_resume_gives_the_uninterrupted_result(tmp_path, method):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    run = SMALL_RUN + ["--method", method]
    assert cli(*run, "--out", str(whole)).returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "fibersheet", *run, "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    generation = -1
    while time.time() < deadline and generation < 3:
        time.sleep(0.05)
        try:
            generation = pickle.loads((killed / "checkpoint.pkl").read_bytes()).generation
        except (OSError, EOFError, pickle.UnpicklingError):
            pass
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= generation < 9, "the run should be killed part-way"
    assert json.loads((killed / "status.json").read_text())["state"] == "running"
    resumed = cli(*run, "--out", str(killed), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    for name in ("best.json", "history.json"):
        assert json.loads((killed / name).read_text()) == json.loads((whole / name).read_text())
    # Timing carries over the kill (a generation killed between its checkpoint and its clock may be missing).
    generations = [t["generation"] for t in json.loads((killed / "timing.json").read_text())]
    assert generations == sorted(set(generations)) and generations[-1] == json.loads(
        (whole / "history.json").read_text())[-1]["generation"] and len(generations) >= generation


def test_quick_preset_writes_the_whole_run_folder(tmp_path):
    out = tmp_path / "run"
    proc = cli("evolve", "--quick", "--generations", "3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "simulation error" in proc.stdout and str(out) in proc.stdout
    config = json.loads((out / "config.json").read_text())
    # The default method is the memetic search; its quick preset spends 16 sheets a generation.
    assert config["method"] == "memetic" and config["search"]["population"] == 16 and "ga" not in config
    assert config["sheet"]["diameter_voxels"] == 25 and config["device"] == "cpu"
    assert config["scoring"]["align"] is None  # the paper's saddle: Eq. 1 as written
    # The first generation holds the hand design among the saddle's even lattices; a sheet that makes the
    # target's own shape cannot be beaten, so the run stops there and says so.
    assert json.loads((out / "status.json").read_text()) == {"state": "complete", "generations": 1, "stopped": "exact"}
    assert "stopped early" in proc.stdout
    report = cli("report", str(out), "--out", str(tmp_path / "report.md"))
    assert report.returncode == 0 and "1 generation (of 3 planned; stopped at an exact match" in report.stdout
    best = json.loads((out / "best.json").read_text())
    assert len(best["designs"]) == 1 and len(best["designs"][0]["top"]) == 5
    assert best["best_error"] == pytest.approx(min(d["error"] for d in best["designs"])) and best["best_error"] == 0
    history = json.loads((out / "history.json").read_text())
    assert [h["generation"] for h in history] == [0] and history[0]["evaluations"] == 16
    assert (out / "history.csv").read_text().startswith("trial,generation,best_error,mean_error,evaluations")
    timing = json.loads((out / "timing.json").read_text())
    assert [t["generation"] for t in timing] == [0]
    assert all(0 < t["sim_s"] <= t["wall_s"] and t["steps_max"] > 0 for t in timing)
    heights = np.load(out / "best_heights.npz")
    assert heights["heights"].shape == (1, 25, 25) and heights["target"].shape == (25, 25)
    for png in ("fibers.png", "heights.png", "error.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert any((out / "tb").iterdir())
    # The best design can be simulated again from best.json.
    again = cli("simulate", str(out / "best.json"), "--diameter", "25")
    assert again.returncode == 0, again.stderr


@pytest.mark.parametrize("args, message", [
    (["--target", "banana"], "unknown target 'banana'"),
    (["--population", "0"], "population must be a positive integer"),
    (["--fibers-per-face", "0"], "--fibers-per-face 0: a face takes 1 to 25 fibers"),
])
def test_bad_evolve_input_leaves_no_run_folder(tmp_path, args, message):
    out = tmp_path / "run"
    proc = cli("evolve", "--quick", "--out", str(out), *args)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_malformed_target_file_and_resume_errors(tmp_path):
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((7, 7)))
    proc = cli("evolve", "--quick", "--target", str(bad), "--out", str(tmp_path / "r"))
    assert proc.returncode == 2 and "expected (25, 25)" in proc.stderr and not (tmp_path / "r").exists()
    proc = cli("evolve", "--quick", "--resume", "--out", str(tmp_path / "none"))
    assert proc.returncode == 2 and "nothing to resume" in proc.stderr


def test_report_tables_from_run_folders(tmp_path):
    out = tmp_path / "run"
    assert cli(*SMALL_RUN[:-4], "--fibers-per-face", "2", "--generations", "2", "--out", str(out)).returncode == 0
    proc = cli("report", str(out), "--out", str(tmp_path / "report.md"))
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "report.md").read_text()
    assert "| Design | Simulation error | Paper |" in text and "| 2 |" in text  # two trials
    assert "Hausdorff distances, top surface" in text and "Hausdorff distances, bottom surface" in text
    assert "| 5 |" in text and "17.98" in text and "16.33" in text
    best = json.loads((out / "best.json").read_text())
    assert f"{best['designs'][0]['error']:.2%}" in text
    # A 15-voxel run of 2 fibers is not the paper's protocol, and the report says so beside the paper's numbers.
    assert "**Not the paper's protocol**" in text and "15-voxel sheet (paper: 50)" in text
    assert "population 5 (paper: 20)" in text and "2 fibers per face (paper: 5)" in text
    assert "the hand design scores 0 % on it" in text
    proc = cli("report", str(out), str(tmp_path / "nothing"), str(tmp_path))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{tmp_path / 'nothing'}: not a finished run folder" in proc.stderr
    assert f"{tmp_path}: not a finished run folder (no config.json or best.json)" in proc.stderr


def test_random_control_is_seeded_and_in_the_papers_range():
    from optim.report import random_control

    assert random_control(5, seed=1) == random_control(5, seed=1)
    assert 12 < random_control(5) < 22 and 12 < random_control(7) < 22


def test_an_older_checkpoint_with_tops_in_its_memo_still_loads(tmp_path, evaluator):
    from optim.run import load_checkpoint

    state = start(GAConfig(fibers_per_face=1, population=2, generations=1, seed=2), evaluator)
    errors = dict(state.memo[0])
    state.memo[0] = {k: (v, np.zeros((15, 15))) for k, v in errors.items()}
    (tmp_path / "checkpoint.pkl").write_bytes(pickle.dumps(state))
    assert load_checkpoint(tmp_path / "checkpoint.pkl").memo[0] == errors


def test_a_run_folder_of_before_the_search_key_still_resumes(tmp_path):
    from optim.ga import GA
    from optim.run import RunError, evolve

    out = tmp_path / "run"
    settings = dict(fibers_per_face=1, population=2, generations=2, seed=5)
    first = evolve(out, "saddle", GA(GAConfig(**settings)), TINY, progress=False)
    config = json.loads((out / "config.json").read_text())
    config["ga"] = config.pop("search")  # as 0.1 wrote it, without first_trial
    del config["ga"]["first_trial"]
    (out / "config.json").write_text(json.dumps(config))
    again = evolve(out, "saddle", GA(GAConfig(**settings)), TINY, resume=True, progress=False)
    assert again["designs"] == first["designs"]
    with pytest.raises(RunError, match="different settings \\(search\\)"):
        evolve(out, "saddle", GA(GAConfig(**{**settings, "population": 3})), TINY, resume=True, progress=False)


def test_a_users_target_is_scored_with_offset_and_tilt_removed_and_both_errors_reported(tmp_path):
    from sim.targets import unit_coords

    x, y = unit_coords(15)
    target = saddle(TINY) + 5e-3 + 2e-3 * x  # the saddle with a zero and a tilt of its own
    path = tmp_path / "shifted.npy"
    np.save(path, target)
    out = tmp_path / "run"
    proc = cli("evolve", "--target", str(path), "--diameter", "15", "--population", "4", "--generations", "2",
               "--trials", "1", "--fibers-per-face", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "offset and tilt to the target removed" in proc.stdout and "literal Eq. 1" in proc.stdout
    assert json.loads((out / "config.json").read_text())["scoring"]["align"] == "plane"
    best = json.loads((out / "best.json").read_text())
    assert best["align"] == "plane" and best["sheet"]["diameter_voxels"] == 15
    top = np.load(out / "best_heights.npz")["heights"][0]
    design = best["designs"][0]
    assert design["error"] == pytest.approx(simulation_error(top, target, align="plane"))
    assert design["error_eq1"] == pytest.approx(simulation_error(top, target))
    assert abs(design["error_eq1"] - design["error"]) > 0.01  # the two measures differ here


def test_report_gives_the_floor_for_a_paper_target_on_the_papers_sheet(tmp_path):
    """The best error any method reached (bench/NOTES.md) stands beside a 50-voxel saddle run."""
    from optim.report import FLOOR, report
    from sim import SheetSpec, hand_saddle

    run = tmp_path / "run"
    run.mkdir()
    config = {"method": "memetic", "target": "saddle", "sheet": SheetSpec().to_dict(), "device": "cpu",
              "search": {"fibers_per_face": 5, "population": 48, "generations": 50, "trials": 2, "seed": 0},
              "scoring": {"align": None}}
    (run / "config.json").write_text(json.dumps(config))
    hand = hand_saddle(50).to_dict()
    shifted = {"top": [[0, 13, 49, 13]], "bottom": [[13, 0, 13, 49]]}
    (run / "best.json").write_text(json.dumps({"evaluations": 4800, "designs": [
        {"error": 0.05, **hand}, {"error": 0.04, **shifted}]}))
    text = report([run])
    assert f"{FLOOR['saddle']['error']:.2%}" in text and "best error any method has reached" in text
    # A 25-voxel run is another sheet: no floor is claimed for it.
    config["sheet"] = SheetSpec(diameter_voxels=25).to_dict()
    (run / "config.json").write_text(json.dumps(config))
    (run / "best.json").write_text(json.dumps({"evaluations": 4800, "designs": [
        {"error": 0.05, **hand_saddle(25).to_dict()}, {"error": 0.04, **hand_saddle(25).to_dict()}]}))
    assert "best error any method has reached" not in report([run])
