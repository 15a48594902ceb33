"""Splitting a batch into shards (threads on the CPU, devices on a GPU host) never changes a result."""

import numpy as np
import pytest
import warp as wp

from sim import RelaxConfig, SheetSpec, simulate
from sim.devices import plan_shards, resolve_devices
from sim.fibers import FiberPattern

TINY = SheetSpec(diameter_voxels=13)
DESIGNS = [
    FiberPattern(top=((0, 6, 12, 6),), bottom=((6, 0, 6, 12),)),
    FiberPattern(top=((1, 2, 11, 10),)),
    FiberPattern(),
    FiberPattern(bottom=((0, 3, 12, 9), (3, 0, 9, 12))),
    FiberPattern(top=((2, 2, 10, 2),), bottom=((2, 10, 10, 10),)),
]


@pytest.fixture(scope="module")
def whole():
    return simulate(DESIGNS, spec=TINY, shards=1)


@pytest.mark.parametrize("shards", [2, 3, 5, 9])
def test_sharded_batch_is_bitwise_the_whole_batch(whole, shards):
    parts = simulate(DESIGNS, spec=TINY, shards=shards)
    assert whole.converged.all()
    np.testing.assert_array_equal(parts.positions, whole.positions)
    np.testing.assert_array_equal(parts.steps, whole.steps)
    np.testing.assert_array_equal(parts.materials, whole.materials)
    assert parts.patterns == whole.patterns


def test_shards_over_a_device_list(whole):
    parts = simulate(DESIGNS, spec=TINY, device="cpu, cpu", shards=4)
    np.testing.assert_array_equal(parts.heights, whole.heights)


def test_progress_counts_sheets_over_all_shards():
    seen = []
    simulate(DESIGNS, spec=TINY, shards=2, progress=lambda steps, done: seen.append(done),
             config=RelaxConfig(check_every=50))
    assert max(seen) == len(DESIGNS)


def test_progress_may_be_a_flag(whole, capsys):
    for flag in (False, None, True):
        result = simulate(DESIGNS, spec=TINY, shards=2, progress=flag)
        np.testing.assert_array_equal(result.positions, whole.positions)
    assert "simulating 5 sheet(s)" in capsys.readouterr().err  # True draws a bar
    with pytest.raises(ValueError, match="progress must be"):
        simulate(DESIGNS, spec=TINY, progress="yes")


def test_plan_is_contiguous_balanced_and_round_robin():
    plan = plan_shards(10, ["cpu", "cpu"], shards=3)
    assert [list(idx) for _, idx in plan] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert len(plan_shards(2, ["cpu"], shards=8)) == 2  # never an empty shard
    assert len(plan_shards(7, ["cpu"])) >= 1


@pytest.mark.parametrize("bad, words", [
    ("tpu", "unknown device 'tpu'"), ("", "no device"), (" , ", "no device"),
])
def test_bad_devices_are_named(bad, words):
    with pytest.raises(ValueError, match=words):
        resolve_devices(bad)


@pytest.mark.skipif(wp.is_cuda_available(), reason="checks the message on a machine without a GPU")
def test_cuda_without_a_gpu_is_a_clear_error():
    for name in ("cuda", "cuda:all"):
        with pytest.raises(ValueError, match="CUDA"):
            simulate(DESIGNS[:1], spec=TINY, device=name)


def test_bad_shard_count():
    with pytest.raises(ValueError, match="shards must be a positive integer"):
        simulate(DESIGNS[:1], spec=TINY, shards=0)


def test_cli_names_an_unknown_device(tmp_path):
    import subprocess
    import sys

    design = tmp_path / "d.json"
    design.write_text('{"top": [[0, 6, 12, 6]], "bottom": []}')
    proc = subprocess.run([sys.executable, "-m", "fibersheet", "simulate", str(design), "--diameter", "13",
                           "--device", "tpu:0"], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "unknown device 'tpu:0'" in proc.stderr and "Traceback" not in proc.stderr
