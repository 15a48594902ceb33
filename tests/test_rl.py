"""Amortized design: training on the target distribution (CNN policy, exact resume, model card), and designing
for held-out targets in one pass or as the start of a short search. 15-voxel sheets and budgets of tens of
sheets: these test the machinery, not what a policy learns."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import optim.rl as rl
from optim.policy import AreaPool, GridCNN, load_policy
from optim.rl import RLConfig, train
from sim import SheetSpec

TINY = SheetSpec(diameter_voxels=15)
SMALL = RLConfig(num_envs=4, checkpoint_every=8, pool_size=4, held_out_per_family=1)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "fibersheet", *args], capture_output=True, text=True, timeout=900)


class Killed(Exception):
    pass


def test_training_resumes_exactly_after_a_kill(tmp_path, monkeypatch):
    whole = train(tmp_path / "whole", "distribution", budget=16, spec=TINY, config=SMALL, progress=False)
    saved = rl._save_all

    def dies_after_the_first_checkpoint(*args):
        saved(*args)
        raise Killed

    monkeypatch.setattr(rl, "_save_all", dies_after_the_first_checkpoint)
    with pytest.raises(Killed):
        train(tmp_path / "cut", "distribution", budget=16, spec=TINY, config=SMALL, progress=False)
    monkeypatch.setattr(rl, "_save_all", saved)
    assert json.loads((tmp_path / "cut" / "model_seed0.card.json").read_text())["status"] == "training"
    again = train(tmp_path / "cut", "distribution", budget=16, spec=TINY, config=SMALL, resume=True, progress=False)
    # Killed and resumed ends exactly where the run that was never stopped ends: the same weights, the same
    # episodes (every rollout's errors), the same best design.
    a, b = (load_policy(tmp_path / name / "model_seed0.zip")[0].policy.state_dict() for name in ("whole", "cut"))
    assert all(torch.equal(a[key], b[key]) for key in a)
    history = [json.loads((tmp_path / name / "history.json").read_text()) for name in ("whole", "cut")]
    assert history[0] == history[1] and len(history[0]) == 2 and history[0][-1]["evaluations"] == 16
    assert whole["designs"][0]["top"] == again["designs"][0]["top"] and whole["best_error"] == again["best_error"]
    # A finished run given a larger budget trains on from where it stopped.
    more = train(tmp_path / "cut", "distribution", budget=24, spec=TINY, config=SMALL, resume=True, progress=False)
    assert more["evaluations"] == 24
    assert json.loads((tmp_path / "cut" / "history.json").read_text())[:2] == history[0]
    with pytest.raises(ValueError, match=r"rl.reward"):
        train(tmp_path / "cut", "distribution", budget=40, spec=TINY, resume=True, progress=False,
              config=RLConfig(num_envs=4, pool_size=4, held_out_per_family=1, reward="delta"))


def test_cnn_policy_trains_on_a_tiny_budget(tmp_path):
    summary = train(tmp_path / "cnn", "saddle", budget=16, spec=TINY, config=SMALL, progress=False)
    assert summary["evaluations"] == 16
    model, meta = load_policy(tmp_path / "cnn" / "model_seed0.zip")
    assert isinstance(model.policy.features_extractor, GridCNN) and meta["policy_net"] == "cnn"
    # The same seed builds the same untrained network; training moved the convolutions' weights.
    from envs.sb3 import SB3VecEnv

    plan = rl.rollout_plan(16, 5, SMALL)
    fresh = rl._new_model(SMALL, SB3VecEnv.make(4, target="saddle", spec=TINY), plan, 5, 16, 0, "cpu")
    before, after = fresh.policy.features_extractor.cnn, model.policy.features_extractor.cnn
    assert all(not torch.equal(p, q) for p, q in zip(before.parameters(), after.parameters()))
    card = json.loads((tmp_path / "cnn" / "model_seed0.card.json").read_text())
    assert card["status"] == "complete" and card["sheets_seen"]["training"] == 16
    result = card["evaluation"]["summary"]
    assert result["what"] == "target" and np.isfinite(result["mean_error"])
    # The flat MLP stays available.
    mlp = rl._new_model(RLConfig(num_envs=4, policy_net="mlp"), SB3VecEnv.make(4, target="saddle", spec=TINY),
                        plan, 5, 16, 0, "cpu")
    assert not isinstance(mlp.policy.features_extractor, GridCNN)


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """A policy of the distribution, trained through the command line (tiny: it has learned next to nothing)."""
    out = tmp_path_factory.mktemp("rl") / "policy"
    proc = cli("train", "--target", "distribution", "--diameter", "15", "--budget", "16", "--envs", "4",
               "--pool-size", "4", "--held-out-per-family", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "training on 16 sheets per seed" in proc.stdout and "one-shot held-out error (6 held-out targets)" in \
        proc.stdout
    return out


def test_train_writes_a_model_card_and_tensorboard_curves(policy):
    card = json.loads((policy / "model_seed0.card.json").read_text())
    assert card["target"] == "distribution" and card["algo"] == "ppo" and card["reward"] == "final"
    assert card["distribution"]["families"] == ["saddle", "monkey_saddle", "design"]
    assert card["sheets_seen"] == {"training": 16, "imitation": 0, "distribution_pool": 4, "evaluation": 6}
    assert card["held_out"]["never_in_training"] == ["cylinder", "twist", "two_saddles"]
    assert set(card["evaluation"]["summary"]["by_family"]) == set(card["held_out"]["families"])
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(policy / "tb" / "sheets_seed0")).Reload()
    steps = [e.step for e in events.Scalars("rl/episode_mean_error")]
    assert steps == [8, 16] and [e.step for e in events.Scalars("rl/held_out_error")] == [16]
    best = json.loads((policy / "best.json").read_text())
    assert best["evaluations"] == 16 and np.isfinite(best["best_error"])


def test_design_scores_the_held_out_set_and_refines_a_held_out_target(policy, tmp_path, capsys):
    from fibersheet.cli import main

    out = tmp_path / "held"
    proc = cli("design", "--policy", str(policy / "model_seed0.zip"), "--held-out", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "held_out.json").read_text())
    assert [r["family"] for r in summary["rows"]] == ["saddle", "monkey_saddle", "design", "cylinder", "twist",
                                                       "two_saddles"]
    assert all(np.isfinite(r["one_shot_error"]) and len(r["one_shot_design"]["top"]) == 5 for r in summary["rows"])
    assert "| **mean** |" in proc.stdout and (out / "held_out.png").read_bytes()[:4] == b"\x89PNG"
    # One held-out target given as a user gives it, refined with the search's own run folder.
    target, refined_json = out / "targets" / "cylinder-0.npy", tmp_path / "refined.json"
    proc = cli("design", "--policy", str(policy / "model_seed0.zip"), "--target", str(target), "--refine", "10",
               "--run", str(tmp_path / "search"), "--out", str(refined_json))
    assert proc.returncode == 0, proc.stderr
    refined = json.loads(refined_json.read_text())
    # The search simulates the policy's design among its sheets: the same error as the one-shot design's (one
    # sheet settles as it would in any batch), and its best is no worse.
    assert refined["policy_error"] == pytest.approx(summary["rows"][3]["one_shot_error"], rel=1e-9)
    assert refined["error"] <= refined["policy_error"] and refined["sheet"]["diameter_voxels"] == 15
    assert json.loads((tmp_path / "search" / "best.json").read_text())["evaluations"] == 10
    assert (tmp_path / "search" / "policy.json").exists()
    # The refined design carries its sheet: simulate takes the 15-voxel sheet from it.
    assert main(["simulate", str(refined_json)]) == 0
    assert "sheet: 15 voxels" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--target", "saddle", "--refine", "10"], "give it with --run DIR"),
    (["--held-out"], "give it with --out DIR"),
    (["--target", "saddle", "--refine", "0", "--run", "r"], "at least 2"),
])
def test_design_bad_usage_is_a_clear_error(policy, args, message, capsys):
    from fibersheet.cli import main

    assert main(["design", "--policy", str(policy / "model_seed0.zip"), *args]) == 2
    assert message in capsys.readouterr().err


def test_a_policy_for_another_sheet_is_a_clear_error(policy, tmp_path, capsys):
    from fibersheet.cli import main

    wrong = tmp_path / "other"
    wrong.mkdir()
    (wrong / "model_seed0.zip").write_bytes((policy / "model_seed0.zip").read_bytes())
    card = json.loads((policy / "model_seed0.card.json").read_text())
    (wrong / "model_seed0.card.json").write_text(json.dumps({**card, "diameter_voxels": 25}))
    assert main(["design", "--policy", str(wrong / "model_seed0.zip"), "--target", "saddle"]) == 2
    assert "trained for another sheet" in capsys.readouterr().err


@pytest.mark.parametrize("side", [7, 8, 13, 25])
def test_area_pool_is_the_adaptive_average_pool(side):
    x = torch.randn(3, 4, side, side, dtype=torch.float32)
    ours, torchs = AreaPool(side, 6)(x), torch.nn.AdaptiveAvgPool2d(6)(x)
    assert ours.shape == torchs.shape == (3, 4, 6, 6)
    assert torch.allclose(ours, torchs, atol=1e-6)
