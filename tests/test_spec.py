"""A sheet from a JSON settings file (``--spec``, the env's ``spec=``), and clear errors for a bad one."""

import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import envs  # noqa: F401  (registers FiberSheet-v0)
from sim import SheetSpec, hand_saddle
from sim.spec import as_spec, load_spec


def cli(*args):
    return subprocess.run([sys.executable, "-m", "fibersheet", *args], capture_output=True, text=True, timeout=600)


def write(path, obj):
    path.write_text(json.dumps(obj))
    return path


def test_a_spec_round_trips_through_json(tmp_path):
    spec = SheetSpec(diameter_voxels=21, voxel_size_m=0.003, active_growth=0.25)
    assert load_spec(write(tmp_path / "s.json", spec.to_dict())) == spec
    assert SheetSpec.from_dict({"fiber_modulus_pa": 5e6}) == SheetSpec(fiber_modulus_pa=5e6)  # the rest: defaults


@pytest.mark.parametrize("data, message", [
    ({"voxel_size": 0.003}, r"unknown sheet setting\(s\) 'voxel_size'; the settings are diameter_voxels"),
    ({"voxel_size_m": "0.003"}, "voxel_size_m must be a positive finite number, got '0.003'"),
    ({"active_growth": "0.3"}, "active_growth must be a finite fraction"),
    ({"passive_modulus_pa": True}, "passive_modulus_pa must be a positive finite number, got True"),
    ({"diameter_voxels": 25.0}, "diameter_voxels must be an integer, got 25.0"),
    ([1, 2], "a sheet spec is an object of settings"),
])
def test_bad_settings_are_named(tmp_path, data, message):
    path = write(tmp_path / "bad.json", data)
    with pytest.raises(ValueError, match=f"{path}: {message}"):
        load_spec(path)


def test_unreadable_files_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no such sheet spec file"):
        load_spec(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text('{"voxel_size_m": 0.003,')
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        load_spec(tmp_path / "broken.json")
    with pytest.raises(ValueError, match="cannot read the sheet spec"):
        load_spec(tmp_path)  # a folder


def test_diameter_is_a_shortcut_that_must_agree():
    assert as_spec({"active_growth": 0.2}, diameter=15) == SheetSpec(diameter_voxels=15, active_growth=0.2)
    assert as_spec(None, diameter=15) == SheetSpec(diameter_voxels=15)
    with pytest.raises(ValueError, match="diameter 25 disagrees with the spec's diameter_voxels 15"):
        as_spec(SheetSpec(diameter_voxels=15), diameter=25)
    with pytest.raises(ValueError, match="spec must be a SheetSpec"):
        as_spec(15)


def test_env_takes_a_spec_as_an_object_a_dict_or_a_file(tmp_path):
    spec = SheetSpec(diameter_voxels=15, active_growth=0.2)
    path = write(tmp_path / "s.json", spec.to_dict())
    for given in (spec, spec.to_dict(), path, str(path)):
        env = gymnasium.make("FiberSheet-v0", spec=given)
        assert env.unwrapped.spec_sheet == spec and env.observation_space["top"].shape == (15 * 15,)
    vec = gymnasium.make_vec("FiberSheet-v0", num_envs=2, spec=path)
    assert vec.single_observation_space["top"].shape == (15 * 15,)
    with pytest.raises(ValueError, match="unknown sheet setting"):
        gymnasium.make("FiberSheet-v0", spec={"diameter": 15})


def test_simulate_uses_every_setting_of_the_file(tmp_path):
    """No growth, no shape: the moduli and growth of the file reach the simulator, not only its diameter."""
    design = write(tmp_path / "d.json", hand_saddle(15).to_dict())
    spec = write(tmp_path / "still.json", {"diameter_voxels": 15, "active_growth": 0.0})
    out = tmp_path / "r.npz"
    proc = cli("simulate", str(design), "--spec", str(spec), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert np.nanmax(np.abs(np.load(out)["heights"])) < 1e-6
    proc = cli("simulate", str(design), "--spec", str(spec), "--diameter", "15", "--out", str(out))
    assert proc.returncode == 0, proc.stderr  # a --diameter that agrees is fine


def test_evolve_records_the_files_sheet(tmp_path):
    spec = write(tmp_path / "soft.json", {"passive_modulus_pa": 50_000.0})  # the diameter: --quick's 25
    out = tmp_path / "run"
    proc = cli("evolve", "--quick", "--spec", str(spec), "--generations", "2", "--population", "4", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    sheet = json.loads((out / "config.json").read_text())["sheet"]
    assert sheet == SheetSpec(diameter_voxels=25, passive_modulus_pa=50_000.0).to_dict()


@pytest.mark.parametrize("command", [
    ["simulate", "D"], ["evolve", "--quick", "--out", "OUT"], ["compare", "--quick", "--out", "OUT"],
    ["capture", "--live", "--design", "D", "--out", "OUT"], ["template", "D", "--out", "OUT/t.svg"],
    ["train", "--out", "OUT"],
])
def test_every_command_names_a_bad_spec(tmp_path, command):
    design = write(tmp_path / "d.json", hand_saddle(25).to_dict())
    args = [str(design) if a == "D" else a.replace("OUT", str(tmp_path / "out")) for a in command]
    unknown = write(tmp_path / "unknown.json", {"diameter_voxels": 25, "moduli": 1})
    proc = cli(*args, "--spec", str(unknown))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "unknown sheet setting(s) 'moduli'" in proc.stderr
    proc = cli(*args, "--spec", str(unknown.with_name("none.json")))
    assert proc.returncode == 2 and "no such sheet spec file" in proc.stderr
    proc = cli(*args, "--spec", str(write(tmp_path / "s.json", {"diameter_voxels": 25})), "--diameter", "15")
    assert proc.returncode == 2 and "--diameter 15 disagrees with diameter_voxels 25" in proc.stderr
    assert not (tmp_path / "out").exists()
