"""CMA-ES, AFPO, RL and the equal-budget comparison."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from optim.afpo import AFPO, AFPOConfig, dominates, extra_objectives, pareto_fronts, survivors
from optim.cmaes import CMAES, CMAConfig
from optim.evaluate import Evaluator
from sim import SheetSpec, simulate
from sim.fibers import FiberPattern
from sim.metrics import simulation_error

TINY = SheetSpec(diameter_voxels=15)


@pytest.fixture(scope="module")
def known_target():
    """The shape of a known design, so a perfect answer exists."""
    design = FiberPattern(top=((0, 4, 14, 5), (0, 10, 14, 9)), bottom=((4, 0, 5, 14), (10, 0, 9, 14)))
    return simulate(design, spec=TINY).top[0]


def test_cmaes_reduces_the_error_of_its_own_seeded_start(known_target):
    evaluator = Evaluator(known_target, TINY)
    method = CMAES(CMAConfig(fibers_per_face=2, population=8, generations=8, seed=3))
    state = method.start(evaluator)
    first = state.best_errors[0]
    for _ in range(7):
        state = method.step(state, evaluator)
    assert state.best_errors[0] < first
    # The reported best is the simulator's error of the reported genome.
    from optim.evaluate import genome_to_pattern
    again = simulate(genome_to_pattern(state.best_genomes[0]), spec=TINY).top[0]
    assert simulation_error(again, known_target) == pytest.approx(state.best_errors[0])
    errors = [r["best_error"] for r in state.history]
    assert errors == sorted(errors, reverse=True)


def test_cmaes_trials_are_independent_and_seeded(known_target):
    evaluator = Evaluator(known_target, TINY)

    def run(trials):
        method = CMAES(CMAConfig(fibers_per_face=2, population=6, generations=3, trials=trials, seed=9))
        state = method.start(evaluator)
        for _ in range(2):
            state = method.step(state, evaluator)
        return state

    one, two = run(1), run(2)
    np.testing.assert_array_equal(one.best_genomes[0], two.best_genomes[0])
    assert one.best_errors[0] == two.best_errors[0]


def test_pareto_logic_on_hand_made_tables():
    assert dominates(np.array([1, 1]), np.array([1, 2]))
    assert not dominates(np.array([1, 1]), np.array([1, 1]))
    assert not dominates(np.array([0, 3]), np.array([1, 2]))
    # (age, error): 0 and 2 trade off; 1 is dominated by 0; 3 is dominated by 1 and 0.
    table = np.array([[0, 0.5], [1, 0.6], [3, 0.1], [2, 0.9]])
    assert pareto_fronts(table) == [[0, 2], [1], [3]]
    assert sorted(survivors(table, table[:, 1], 3)) == [0, 1, 2]
    # The last front is cut by error: of the tied front {1, 3}, 1 has the lower error.
    table = np.array([[0, 0.2], [1, 0.3], [1, 0.3], [0, 0.9]])
    assert survivors(table, table[:, 1], 2) == [0, 1]


def test_afpo_ages_and_newcomer(known_target):
    evaluator = Evaluator(known_target, TINY)
    method = AFPO(AFPOConfig(fibers_per_face=2, population=6, generations=3, seed=1))
    state = method.start(evaluator)
    assert (state.ages == 0).all()
    best0 = state.errors.min()
    state = method.step(state, evaluator)
    assert state.ages.max() >= 1 and state.errors.min() <= best0
    assert state.evaluations <= 12  # 6 initial + 6 new (5 children and 1 newcomer)


def test_afpo_extra_objectives_and_front(known_target):
    genome = np.array([[[0, 7, 14, 7], [7, 0, 7, 14]], [[0, 0, 1, 0], [3, 3, 3, 10]]])
    length, count, crossings = extra_objectives(genome, ("length", "count", "crossings"), 15)
    assert count == 3  # the (0,0)-(1,0) fiber misses the disc
    assert crossings == 1  # the two top fibers share the centre voxel
    assert length == 15 + 15 + 8
    evaluator = Evaluator(known_target, TINY)
    method = AFPO(AFPOConfig(fibers_per_face=2, population=6, generations=2, seed=2, objectives=("length", "count")))
    state = method.step(method.start(evaluator), evaluator)
    front = method.front(state)[0]
    assert front and all({"error", "length", "count", "top", "bottom"} <= set(d) for d in front)
    objs = np.array([[d["error"], d["length"], d["count"]] for d in front])
    assert not any(dominates(objs[a], objs[b]) for a in range(len(objs)) for b in range(len(objs)))


def cli(*args):
    return subprocess.run([sys.executable, "-m", "fibersheet", *args], capture_output=True, text=True, timeout=900)


def test_bad_policy_files_are_clear_errors(tmp_path):
    proc = cli("design", "--policy", str(tmp_path / "none.zip"), "--target", "saddle")
    assert proc.returncode == 2 and "no such policy file" in proc.stderr
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip")
    (tmp_path / "config.json").write_text(json.dumps({"algo": "ppo", "fibers_per_face": 5, "diameter_voxels": 15}))
    proc = cli("design", "--policy", str(junk), "--target", "saddle")
    assert proc.returncode == 2 and "not a stable-baselines3 policy" in proc.stderr and "Traceback" not in proc.stderr


def test_compare_runs_the_batched_methods_on_their_budget(tmp_path):
    out = tmp_path / "cmp"
    proc = cli("compare", "--quick", "--targets", "saddle", "--methods", "memetic,ngopt", "--budget", "48",
               "--seeds", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = {r["method"]: r for r in json.loads((out / "compare.json").read_text())}
    assert set(rows) == {"memetic", "ngopt"}
    assert rows["ngopt"]["evaluations"] <= 2 * 48
    for r in rows.values():
        assert len(r["errors"]) == 2 and 0 <= r["best_error"] <= r["mean_error"] < 2
    # The 15-voxel saddle is the hand design's shape, an even lattice the memetic search lays in its first
    # generation; no sheet beats the target's own shape, so each seed stops there.
    assert max(rows["memetic"]["errors"]) < 1e-9 and rows["ngopt"]["best_error"] > 0
    assert rows["memetic"]["evaluations"] < 2 * 48
    for run in rows["memetic"]["runs"]:
        assert json.loads((Path(run) / "status.json").read_text())["stopped"] == "exact"
    assert "Warning" not in proc.stderr and "Traceback" not in proc.stderr
    # The same command again finds every cell finished: it simulates nothing and prints the same table.
    again = cli("compare", "--quick", "--targets", "saddle", "--methods", "memetic,ngopt", "--budget", "48",
                "--seeds", "2", "--out", str(out))
    assert again.returncode == 0 and again.stdout == proc.stdout, again.stderr
    assert again.stderr.count("finished before, skipped") == 2 and "generations" not in again.stderr


def test_compare_quick_writes_every_output(tmp_path):
    out = tmp_path / "cmp"
    proc = cli("compare", "--quick", "--targets", "saddle,monkey_saddle", "--methods", "ga,cmaes,afpo,ppo",
               "--budget", "20", "--seeds", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "compare.json").read_text())
    assert {(r["target"], r["method"]) for r in rows} == {(t, m) for t in ("saddle", "monkey_saddle")
                                                         for m in ("ga", "cmaes", "afpo", "ppo")}
    for r in rows:
        assert len(r["errors"]) == 2 and r["evaluations"] <= 2 * 20 and r["wall_s"] > 0
        assert r["best_error"] <= r["mean_error"]
    text = (out / "compare.md").read_text()
    assert "| saddle | cmaes |" in text and "| monkey_saddle | ppo |" in text
    for t in ("saddle", "monkey_saddle"):
        assert (out / f"{t}.png").read_bytes()[:4] == b"\x89PNG"
    # Nothing but what a user should read: no numpy warnings, bars that say what runs, where the files went.
    assert "Warning" not in proc.stderr and "All-NaN" not in proc.stderr and "empty slice" not in proc.stderr
    assert "monkey_saddle cmaes" in proc.stderr and "saddle ppo seed 1" in proc.stderr
    assert f"results in {out}" in proc.stdout
    # report reads the RL folder and, given the compare folder, each of its runs.
    report = tmp_path / "report.md"
    proc = cli("report", str(out / "saddle" / "ppo"), "--out", str(report))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "method ppo (paper: its GA)" in report.read_text()
    proc = cli("report", str(out), "--out", str(report))
    assert proc.returncode == 0, proc.stderr
    assert report.read_text().count("## saddle (") == 4 and report.read_text().count("## monkey_saddle (") == 4


@pytest.mark.parametrize("args, message", [
    (["--methods", "ga,annealing"], "unknown method"),
    (["--methods", "ga", "--budget", "3"], "below one generation"),
    (["--methods", "ga", "--cpus-per-cell", "2"], "--cpus-per-cell apply to --ray only"),
])
def test_compare_bad_input(tmp_path, args, message):
    proc = cli("compare", "--quick", "--targets", "saddle", "--out", str(tmp_path / "c"), *args)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_compare_without_ray_says_how_to_install_it(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from fibersheet.cli import main; sys.exit(main(['compare', "
            f"'--quick', '--targets', 'saddle', '--methods', 'ga', '--ray', '--out', r'{tmp_path / 'c'}']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 2 and 'pip install -e ".[cluster]"' in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "c").exists()


def test_a_comparison_goes_on_only_with_its_own_settings(tmp_path):
    from optim.grid import GridError, make_settings, open_grid

    out = tmp_path / "c"
    first = open_grid(out, make_settings(["saddle"], ["ga"], 40, 2, per_seed=True))
    # The same settings go on, in the layout the folder began with (a cell per seed), with or without Ray.
    assert open_grid(out, make_settings(["saddle"], ["ga"], 40, 2)) == first
    with pytest.raises(GridError, match="other settings \\(budget: 40 there, 20 asked\\)"):
        open_grid(out, make_settings(["saddle"], ["ga"], 20, 2))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(GridError, match="holds no comparison"):
        open_grid(tmp_path / "other", first)
    with pytest.raises(ValueError, match="unknown target 'sadle'"):
        make_settings(["sadle"], ["ga"], 40, 2)


def test_evolve_unknown_method_is_a_clear_error(tmp_path):
    proc = cli("evolve", "--quick", "--method", "tabu", "--out", str(tmp_path / "r"))
    assert proc.returncode == 2 and "unknown method 'tabu'" in proc.stderr


def test_sac_trains_on_the_box_actions_and_refuses_discrete_ones(tmp_path):
    from optim.rl import RLConfig, train

    summary = train(tmp_path / "sac", "saddle", budget=8, config=RLConfig(algo="sac", num_envs=4), spec=TINY,
                    progress=False)
    assert summary["method"] == "sac" and summary["evaluations"] == 8
    assert (tmp_path / "sac" / "model_seed0.zip").exists()
    with pytest.raises(ValueError, match="SAC needs continuous actions"):
        RLConfig(algo="sac", action="discrete")


def test_ngopt_without_nevergrad_says_how_to_install_it(tmp_path):
    code = ("import sys; sys.modules['nevergrad'] = None; from fibersheet.cli import main; "
            f"sys.exit(main(['evolve', '--quick', '--method', 'ngopt', '--out', r'{tmp_path / 'r'}']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 2 and 'pip install -e ".[ngopt]"' in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "r").exists()


def test_cmaes_restarts_once_its_candidates_round_onto_simulated_designs(known_target):
    """A step size far below a voxel rounds every candidate onto one design: without restarts the trial
    stops finding new sheets; with them it draws a fresh mean each time, and is still seeded and resumable."""
    import pickle

    evaluator = Evaluator(known_target, TINY)

    def run(restart_below, steps, state=None, method=None):
        method = method or CMAES(CMAConfig(fibers_per_face=2, population=6, generations=10, seed=4,
                                           sigma0_fraction=0.002, restart_below=restart_below))
        state = state or method.start(evaluator)
        for _ in range(steps):
            state = method.step(state, evaluator)
        return method, state

    _, stuck = run(0.0, 5)
    assert stuck.evaluations <= 6 + 5 and stuck.restarts == [[]]  # after the first, at most one new a generation
    method, state = run(0.25, 2)
    saved = pickle.dumps(state)
    _, restarted = run(0.25, 3, state, method)
    assert restarted.evaluations >= 4 * 6 and len(restarted.restarts[0]) >= 3
    _, resumed = run(0.25, 3, pickle.loads(saved), CMAES(method.config))
    assert resumed.history == restarted.history and resumed.restarts == restarted.restarts
    np.testing.assert_array_equal(resumed.best_genomes, restarted.best_genomes)
    with pytest.raises(ValueError, match="restart_below"):
        CMAConfig(restart_below=1.0)
