"""``compare --ray`` on a local Ray of 2 workers (one for the module: Ray takes seconds to start): the same
numbers as without Ray, a killed cell that is named, resumes from its checkpoint and ends as it would
have, and a rerun of a finished comparison that does no new work."""

import json
import os
import signal
import threading
import time

import pytest

ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[cluster]" or ".[test]")')

from optim.cluster import RayOptions  # noqa: E402
from optim.compare import compare  # noqa: E402
from sim import SheetSpec  # noqa: E402

# compare --quick (15-voxel sheet, budget 40, 2 seeds, population 10) on one target and two methods: the
# GA's cells take 4 generations, so one can be killed after its second. (PPO is left out for time: its cells
# take three times as long.)
GRID = dict(targets=["saddle"], methods=["memetic", "ga"], budget=40, seeds=2, population=10,
            spec=SheetSpec(diameter_voxels=15))
SAME = ("method", "target", "seeds", "budget_per_seed", "evaluations", "mean_error", "best_error", "std_error",
        "errors")


@pytest.fixture(scope="module")
def ray_session():
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # on the loopback only, as compare's own
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="warning")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    out = tmp_path_factory.mktemp("plain") / "cmp"
    return out, compare(out, **GRID, progress=False)


def kill_after(folder, generations: int, found: dict, done: threading.Event):
    """SIGKILL the process running the cell in ``folder`` once it has checkpointed ``generations``
    generations; record its pid and the timing rows it had written. Gives up once ``done`` is set (the
    comparison has returned), however slow a busy machine makes the cells."""
    while not done.is_set():
        try:
            cell = json.loads((folder / "cell.json").read_text())
            timing = json.loads((folder / "timing.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.01)
            continue
        if cell["state"] == "running" and len(timing) >= generations and (folder / "checkpoint.pkl").exists():
            os.kill(cell["pid"], signal.SIGKILL)
            found.update(pid=cell["pid"], timing=timing)
            return
        time.sleep(0.01)


@pytest.fixture(scope="module")
def on_ray(tmp_path_factory, ray_session):
    """The grid on Ray with no retries, GA seed 1 killed mid-run; then the same command again, which resumes
    it; then once more, with nothing left to do."""
    out = tmp_path_factory.mktemp("ray") / "cmp"
    victim = out / "saddle" / "ga" / "seed1"
    killed, done = {}, threading.Event()
    watcher = threading.Thread(target=kill_after, args=(victim, 2, killed, done))
    watcher.start()
    try:
        first = compare(out, **GRID, progress=False, ray=RayOptions(retries=0))
    finally:
        done.set()
        watcher.join()
    state_after_kill = json.loads((victim / "cell.json").read_text())
    first_md = (out / "compare.md").read_text()
    second = compare(out, **GRID, progress=False, ray=RayOptions(retries=0))
    files = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.parent != out}
    third = compare(out, **GRID, progress=False, ray=RayOptions())
    return dict(out=out, victim=victim, killed=killed, state_after_kill=state_after_kill, first=first,
                first_md=first_md, second=second, third=third, files=files)


def test_a_killed_cell_is_named_and_the_others_finish(on_ray):
    first = on_ray["first"]
    assert on_ray["killed"], "the GA cell finished before it could be killed"
    assert on_ray["state_after_kill"]["state"] == "running"  # it died mid-run, before its end
    assert [f["cell"] for f in first.failures] == ["saddle ga seed 1"]
    assert "died" in first.failures[0]["error"] or "Crashed" in first.failures[0]["error"]
    assert [r["method"] for r in first.rows] == ["memetic"]  # GA, with a seed missing, has no row
    text = on_ray["first_md"]
    assert "## Failed cells" in text and "saddle ga seed 1" in text and "| saddle | ga |" not in text


def test_the_rerun_resumes_the_killed_cell_from_its_checkpoint(on_ray):
    second, victim = on_ray["second"], on_ray["victim"]
    assert second.failures == [] and second.ran == 1 and second.skipped == 3
    timing = json.loads((victim / "timing.json").read_text())
    kept = on_ray["killed"]["timing"]
    # The generations done before the kill are the run's first ones, untouched: it went on, not over.
    assert timing[:len(kept)] == kept and len(timing) == 4
    cell = json.loads((victim / "cell.json").read_text())
    assert cell["state"] == "complete" and cell["pid"] != on_ray["killed"]["pid"]
    assert not (on_ray["out"] / "failed.json").exists() and "Failed" not in (on_ray["out"] / "compare.md").read_text()


def test_ray_gives_the_numbers_and_designs_of_the_plain_comparison(on_ray, plain):
    plain_out, expected = plain
    rows = on_ray["second"].rows
    assert [r["method"] for r in rows] == ["memetic", "ga"]
    for got, want in zip(rows, expected.rows):
        assert {k: got[k] for k in SAME} == {k: want[k] for k in SAME}
    for method in GRID["methods"]:
        together = json.loads((plain_out / "saddle" / method / "best.json").read_text())["designs"]
        for seed in range(2):
            alone = json.loads((on_ray["out"] / "saddle" / method / f"seed{seed}" / "best.json").read_text())
            design = alone["designs"][0]
            assert (design["top"], design["bottom"], design["error"]) == \
                (together[seed]["top"], together[seed]["bottom"], together[seed]["error"])
    assert (on_ray["out"] / "saddle.png").read_bytes()[:4] == b"\x89PNG"


def test_a_rerun_of_a_finished_comparison_does_no_new_work(on_ray):
    third = on_ray["third"]
    assert third.ran == 0 and third.skipped == 4 and third.failures == []
    assert {p: p.stat().st_mtime_ns for p in on_ray["files"]} == on_ray["files"]
    assert [r["errors"] for r in third.rows] == [r["errors"] for r in on_ray["second"].rows]
