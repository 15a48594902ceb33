"""Imitation from hindsight demonstrations (``optim.imitation``): the grid's symmetries the augmentation relies
on, a policy that learns a demonstrated design from its shape, exact resume, and ``train --imitation``.
15-voxel sheets."""

import json

import numpy as np
import pytest
import torch

import optim.rl as rl
from envs.sb3 import SB3VecEnv
from optim.amortized import (
    design,
    held_out_report,
    library_arrays,
    library_errors,
    library_path,
    mask_designs,
    nearest_designs,
    one_shot,
    refine,
)
from optim.evaluate import genome_to_pattern
from optim.imitation import ImitationConfig, canonical, imitate, map_genomes, symmetries
from optim.masks import MAX_EPOCHS, MaskConfig
from optim.policy import load_policy, one_torch_thread
from optim.rl import RLConfig, train
from sim import SheetSpec, simulate
from sim.fibers import fiber_mask

TINY = SheetSpec(diameter_voxels=15)
N = TINY.diameter_voxels


def test_the_grid_symmetries_map_a_design_and_its_shape_onto_another_design_and_its_shape():
    src, maps = symmetries(N)
    genome = np.array([[[0, 3, 14, 9], [2, 2, 9, 12]], [[5, 0, 11, 14], [1, 7, 13, 7]]])
    tops = simulate([genome_to_pattern(map_genomes(genome, f)) for f in maps], spec=TINY).top
    span = np.nanmax(tops[0]) - np.nanmin(tops[0])
    assert span > 1e-3
    for s in range(8):
        # The image's heights are the original's, moved: the physics is the same along x and y.
        np.testing.assert_allclose(tops[s].ravel(), tops[0].ravel()[src[s]], atol=1e-3 * span)  # the settle tolerance
        for fiber in np.concatenate([genome.reshape(-1, 4), [[0, 7, 14, 7], [3, 3, 11, 11], [0, 0, 0, 0]]]):
            moved = map_genomes(fiber[None], maps[s])[0]
            assert (fiber_mask(moved, N).ravel() == fiber_mask(fiber, N).ravel()[src[s]]).all()
    assert len({tuple(row) for row in src}) == 8  # eight different images


def small_model(k, action="box"):
    config = RLConfig(num_envs=2, action=action)
    plan = rl.rollout_plan(8, k, config)
    return rl._new_model(config, SB3VecEnv.make(2, target="saddle", spec=TINY, fibers_per_face=k,
                                                action_type=action), plan, k, 8, 0, "cpu")


@pytest.fixture(scope="module")
def demos():
    """Two designs of 2 + 2 fibers (one of them inert) and their simulated shapes."""
    genomes = np.array([[[[2, 4, 12, 4], [0, 0, 0, 0]], [[9, 1, 9, 13], [4, 2, 4, 12]]],
                        [[[3, 10, 13, 10], [7, 0, 7, 14]], [[0, 0, 0, 0], [1, 6, 13, 6]]]])
    result = simulate([genome_to_pattern(g) for g in genomes], spec=TINY)
    assert result.converged.all()
    return result.top.astype(np.float32), genomes


def test_the_library_scores_every_image_of_every_shape_as_simulation_error_does():
    # The lookup scores a shape's image against a target as the shape against the target's inverse image;
    # it must give what scoring every image itself gives, for both scorings and a mask the grid's symmetries
    # do not keep (a target with a hole).
    from sim.metrics import simulation_error

    n = 11
    rng = np.random.default_rng(3)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    disc = (i - 5) ** 2 + (j - 5) ** 2 <= 30
    shapes = np.where(disc, rng.normal(size=(40, n, n)), np.nan).astype(np.float32)
    holed = np.where(disc, rng.normal(size=(n, n)), np.nan)
    holed[1:3, 4:7] = np.nan
    targets = [np.where(disc, rng.normal(size=(n, n)), np.nan), holed, holed]
    aligns = ["plane", "plane", None]
    got = library_errors(shapes, targets, aligns)
    src, _ = symmetries(n)
    for e, (t, align) in enumerate(zip(targets, aligns)):
        for s in range(8):
            images = shapes.reshape(40, -1)[:, src[s]].reshape(40, n, n)
            np.testing.assert_allclose(got[e, s], simulation_error(images, t, align=align), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="the target is a plane"):
        library_errors(shapes, [np.where(disc, 0.1 + 0.01 * i, np.nan)], ["plane"])


def test_a_library_is_read_once_until_its_file_changes(tmp_path):
    import os

    path = tmp_path / "demos_seed0.npz"
    shapes, genomes = np.zeros((3, 5, 5), np.float32), np.zeros((3, 2, 1, 4), np.int64)
    np.savez(path, targets=shapes, genomes=genomes)
    first = library_arrays(path)
    assert library_arrays(path)[0] is first[0]  # the second lookup reads nothing
    with pytest.raises(ValueError, match="read-only"):
        first[0][0, 0, 0] = 1.0
    np.savez(path, targets=shapes + 1, genomes=genomes)
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # a rewrite within the clock's tick
    again = library_arrays(path)
    assert again[0] is not first[0] and np.all(again[0] == 1.0)


def test_imitation_learns_a_demonstrated_design_from_its_shape(demos):
    targets, genomes = demos
    model = small_model(2)
    config = ImitationConfig(sheets=2, epochs=150, batch=2, validation=0.0, learning_rate=2e-3, augment=False)
    with one_torch_thread():
        info = imitate(model, targets, genomes, config, action="box", height_scale_m=0.025, seed=0, progress=False)
    losses = [row["train_loss"] for row in info["epochs"]]
    assert losses[-1] < 0.05 * losses[0]
    meta = {"fibers_per_face": 2, "action": "box", "diameter_voxels": N, "sheet": TINY.to_dict()}
    shot = one_shot(model, meta, list(targets))
    # The policy's one-shot designs put fibers on the demonstrated voxels, so their shapes are the targets.
    fixed, masks = canonical(genomes, N)
    for row, want in zip(shot["rows"], masks):
        for face, side in enumerate(("top", "bottom")):
            got = np.zeros(N * N, bool)
            for fiber in row["design"][side]:
                got |= fiber_mask(fiber, N).ravel()
            assert (got == want[face].any(0)).all()
        assert row["error"] < 1e-3


def test_imitation_trains_discrete_actions_by_likelihood(demos):
    # Discrete heads learn more slowly (a log-likelihood over four 15-way choices): the loss must fall by half.
    targets, genomes = demos
    model = small_model(2, "discrete")
    config = ImitationConfig(sheets=2, epochs=150, batch=2, validation=0.0, learning_rate=1e-3, augment=False)
    with one_torch_thread():
        info = imitate(model, targets, genomes, config, action="discrete", height_scale_m=0.025, seed=0,
                       progress=False)
    losses = [row["train_loss"] for row in info["epochs"]]
    assert losses[0] == pytest.approx(4 * np.log(N), rel=0.05) and losses[-1] < 0.5 * losses[0]


def test_imitation_resumes_exactly_from_its_checkpoint(demos, tmp_path):
    targets, genomes = demos
    config = ImitationConfig(sheets=2, epochs=3, batch=1, validation=0.0)
    whole = small_model(2)
    imitate(whole, targets, genomes, config, action="box", height_scale_m=0.025, seed=1, progress=False)
    ckpt = tmp_path / "imitation.pt"
    cut = small_model(2)
    first = imitate(cut, targets, genomes, ImitationConfig(sheets=2, epochs=1, batch=1, validation=0.0),
                    action="box", height_scale_m=0.025, seed=1, checkpoint=ckpt, progress=False)
    assert len(first["epochs"]) == 1
    again = small_model(2)  # a fresh process's model, before the checkpoint is read
    info = imitate(again, targets, genomes, config, action="box", height_scale_m=0.025, seed=1, checkpoint=ckpt,
                   progress=False)
    a, b = whole.policy.state_dict(), again.policy.state_dict()
    assert all(torch.equal(a[key], b[key]) for key in a) and len(info["epochs"]) == 3
    # A time limit ends the epochs early (here after the first, which alone passes it) and keeps what they
    # learnt: resumed without it, the run ends where the uncut one did.
    ckpt.unlink()
    limited = imitate(small_model(2), targets, genomes,
                      ImitationConfig(sheets=2, epochs=3, batch=1, validation=0.0, time_limit_s=1e-6),
                      action="box", height_scale_m=0.025, seed=1, checkpoint=ckpt, progress=False)
    assert len(limited["epochs"]) == 1 and limited["time_limited"] and not info["time_limited"]
    resumed = small_model(2)
    imitate(resumed, targets, genomes, config, action="box", height_scale_m=0.025, seed=1, checkpoint=ckpt,
            progress=False)
    c = resumed.policy.state_dict()
    assert all(torch.equal(a[key], c[key]) for key in a)


def test_bad_imitation_settings_are_a_clear_error():
    with pytest.raises(ValueError, match="imitation sheets must be a positive integer"):
        ImitationConfig(sheets=0)
    with pytest.raises(ValueError, match="imitation epochs"):
        ImitationConfig(sheets=4, epochs=0)
    with pytest.raises(ValueError, match="imitation time_limit_s must be a positive number"):
        ImitationConfig(sheets=4, time_limit_s=0)


IMITATED = dict(config=RLConfig(num_envs=4, checkpoint_every=8, pool_size=4, held_out_per_family=1),
                imitation=ImitationConfig(sheets=8, epochs=2, min_relief=0.0), masks=MaskConfig(epochs=2, width=8))


@pytest.fixture(scope="module")
def imitated(tmp_path_factory):
    """A run of ``train --imitation`` with its mask net: the policy, the library and the mask net beside it."""
    run = tmp_path_factory.mktemp("imitated") / "run"
    train(run, "distribution", budget=8, spec=TINY, progress=False, **IMITATED)
    return run


def test_train_imitation_trains_its_mask_net_by_steps_unless_told_its_epochs(tmp_path):
    config = RLConfig(num_envs=4, checkpoint_every=8, pool_size=4, held_out_per_family=1)
    imitation = ImitationConfig(sheets=8, epochs=1, min_relief=0.0)
    train(tmp_path / "run", "distribution", budget=4, spec=TINY, progress=False, config=config,
          imitation=imitation, masks=MaskConfig(width=4))
    card = json.loads((tmp_path / "run" / "model_seed0.card.json").read_text())
    # A few demonstrations give one step an epoch, so the training stops at the most epochs.
    assert len(card["masks"]["epochs"]) == MAX_EPOCHS and (tmp_path / "run" / "masks_seed0.pt").exists()
    train(tmp_path / "none", "distribution", budget=4, spec=TINY, progress=False, config=config,
          imitation=imitation, masks=MaskConfig(epochs=0))
    assert not (tmp_path / "none" / "masks_seed0.pt").exists()


def test_train_imitates_before_reinforcement_learning(imitated, tmp_path):
    config, imitation, masks = IMITATED["config"], IMITATED["imitation"], IMITATED["masks"]
    (tmp_path / "run").symlink_to(imitated, target_is_directory=True)
    card = json.loads((tmp_path / "run" / "model_seed0.card.json").read_text())
    # The mask net trained on the same demonstrations, kept beside the policy.
    assert card["masks"]["file"] == "masks_seed0.pt" and len(card["masks"]["epochs"]) == 2
    assert card["masks"]["demonstrations"] == card["imitation"]["demonstrations"]
    assert (tmp_path / "run" / "masks_seed0.pt").exists()
    assert card["sheets_seen"]["imitation"] == 8 and card["sheets_seen"]["training"] == 8
    assert card["imitation"]["demonstrations"] >= 1 and len(card["imitation"]["epochs"]) == 2
    # The held-out error is measured once after imitation and once at the end.
    assert [e.get("after") for e in card["evaluations"]] == ["imitation", None]
    with np.load(tmp_path / "run" / "demos_seed0.npz") as saved:
        assert saved["genomes"].shape[1:] == (2, 5, 4) and saved["targets"].shape[1:] == (N, N)
    model, _ = load_policy(tmp_path / "run" / "model_seed0.zip")
    assert np.isfinite(card["evaluation"]["summary"]["mean_error"]) and model is not None
    with pytest.raises(ValueError, match="imitation"):
        train(tmp_path / "run", "distribution", budget=16, spec=TINY, config=config, progress=False, resume=True,
              imitation=ImitationConfig(sheets=16, epochs=2), masks=masks)
    with pytest.raises(ValueError, match="masks"):
        train(tmp_path / "run", "distribution", budget=16, spec=TINY, config=config, progress=False, resume=True,
              imitation=imitation, masks=MaskConfig(epochs=3, width=8))
    # The demonstrations are a library: a target that is one of their shapes gets that design, nothing simulated
    # for it but the policy's own design.
    policy = tmp_path / "run" / "model_seed0.zip"
    assert library_path(policy) == tmp_path / "run" / "demos_seed0.npz"
    with np.load(library_path(policy)) as saved:
        shape, genome = saved["targets"][0], saved["genomes"][0]
    np.save(tmp_path / "t.npy", shape)
    found = design(policy, str(tmp_path / "t.npy"))
    assert found["library_error"] < 1e-9 and found["source"] == "library" and found["error"] == found["library_error"]
    assert found["design"] == genome_to_pattern(genome).to_dict()
    # ... and so is each of its shapes turned or mirrored: the lookup returns the design turned alike.
    src, maps = symmetries(N)
    np.save(tmp_path / "turned.npy", shape.ravel()[src[3]].reshape(N, N))
    found = design(policy, str(tmp_path / "turned.npy"))
    assert found["library_error"] < 1e-9 and found["source"] == "library"
    assert found["design"] == genome_to_pattern(map_genomes(genome, maps[3])).to_dict()
    report = held_out_report(policy, tmp_path / "held", batch=4, progress=False)
    assert report["library"]["mean_error"] <= max(r["one_shot_error"] for r in report["rows"]) + 10
    assert all(np.isfinite(r["library_error"]) for r in report["rows"])
    assert "library's nearest" in (tmp_path / "held" / "held_out.md").read_text()
    # The best of one batch has a column of its own, no worse than the one-shot design or the library anywhere.
    assert report["batch_sheets"] == 4 and report["batch_single_s"] > 0
    assert all(r["batch_error"] <= min(r["one_shot_error"], r["library_error"]) + 1e-12 for r in report["rows"])
    assert "best of one batch of 4" in (tmp_path / "held" / "held_out.md").read_text()
    # A refinement starts from the library's nearest designs beside the policy's.
    model, meta = load_policy(policy)
    with pytest.raises(ValueError, match="at least 2"):
        refine(tmp_path / "one", str(tmp_path / "t.npy"), model, meta, budget=1, progress=False)
    near = nearest_designs(policy, model, meta, [str(tmp_path / "t.npy")], 1)
    decodes = mask_designs(policy, meta, [str(tmp_path / "t.npy")], 1, seed=0)
    assert decodes[0].shape == (1, 2, 5, 4)
    refine(tmp_path / "refine", str(tmp_path / "t.npy"), model, meta, budget=40, nearest=near[0][0],
           masks=decodes[0], progress=False)
    start = json.loads((tmp_path / "refine" / "policy.json").read_text())
    assert genome.tolist() in start["initial_designs"] and decodes[0][0].tolist() in start["initial_designs"]
    assert start["starts"] == {"policy": 1, "library": 1, "masks": 1}
    # So does the command line's.
    from fibersheet.cli import main

    assert main(["design", "--policy", str(policy), "--target", str(tmp_path / "t.npy"), "--refine", "40",
                 "--run", str(tmp_path / "cli"), "--out", str(tmp_path / "cli.json")]) == 0
    cli_start = json.loads((tmp_path / "cli" / "policy.json").read_text())
    assert cli_start["starts"] == {"policy": 1, "library": 1, "masks": 1}
    # There the library's nearest designs come with their shapes: known, in the pool, and not simulated again.
    assert start["known_designs"] == 0 and cli_start["known_designs"] > 0
    assert genome.tolist() not in cli_start["initial_designs"]
    # The held-out report's refinements start from all three, and spend their sheets to the sheet.
    report = held_out_report(policy, tmp_path / "held2", refine_sheets=8, progress=False)
    assert report["refine_starts"] == ["policy", "library", "masks"]
    assert all(np.isfinite(r["refined_error"]) and r["refine_sheets"] == 8 for r in report["rows"])


def test_lattice_designs_are_parallel_chords_and_a_bad_share_is_refused():
    """bench/library_mix.py's lattices: each face's fibers on the disc are parallel chords rim to rim."""
    from optim.imitation import demonstrations, lattice_designs
    from sim import RelaxConfig, SheetSpec
    from sim.fibers import fiber_mask

    n = 25
    designs = lattice_designs(np.random.default_rng(0), 40, 5, n)
    assert len(designs) == 40
    faces = 0
    for pattern in designs:
        for face in (pattern.top, pattern.bottom):
            on = [np.subtract(f[2:], f[:2]) for f in face if fiber_mask(f, n).any()]
            faces += bool(on)
            for d in on:
                assert abs(d[0] * on[0][1] - d[1] * on[0][0]) <= 0.15 * np.linalg.norm(d) * np.linalg.norm(on[0])
                assert np.linalg.norm(d) >= n / 3  # rim to rim, not a short piece
    assert faces > 40
    with pytest.raises(ValueError, match="lattices must be a share"):
        demonstrations(4, 5, SheetSpec(diameter_voxels=n), RelaxConfig(), "cpu", 0, lattices=1.5)


def test_one_batch_simulates_its_candidates_together_and_gives_the_best(imitated, tmp_path, capsys):
    from fibersheet.cli import main
    from optim.amortized import batch_designs, one_batch, policy_envs

    policy = imitated / "model_seed0.zip"
    model, meta = load_policy(policy)
    # A target that a textbook layout makes exactly: rows 3, 7 and 11 on top over those columns below (the even
    # spacing int(i 15 / 4)), two spare fibers a face off the disc, as the layouts lay them.
    spare = [[0, 0, 0, 0]] * 2
    hand = {"top": [[0, r, 14, r] for r in (3, 7, 11)] + spare, "bottom": [[r, 0, r, 14] for r in (3, 7, 11)] + spare}
    np.save(tmp_path / "hand.npy", simulate(hand, spec=TINY).top[0])
    target = str(tmp_path / "hand.npy")
    env = policy_envs(model, meta, [target])[0]
    near = nearest_designs(policy, model, meta, [target], 3)[0][0]
    genomes, sources = batch_designs(policy, model, meta, env, 16, seed=3, nearest=near, shifts=0.25)
    plain, plain_sources = batch_designs(policy, model, meta, env, 16, seed=3, nearest=near)
    assert "shifted library" not in plain_sources and "crossed library" in plain_sources  # shifts: off by default
    # The policy's own design first, then at most a quarter each of layouts, decodes and the library's designs
    # with their faces crossed or one face moved whole, samples for what is left; no two the same sheet, and
    # none a library design.
    assert sources[0] == "policy" and sources.count("layout") == 4 and sources.count("masks") <= 4
    assert 1 <= sources.count("crossed library") <= 4 and 1 <= sources.count("shifted library") <= 4
    assert len(genomes) <= 16
    assert set(sources) <= {"policy", "layout", "masks", "crossed library", "shifted library", "policy sample"}
    keys = [genome_to_pattern(g).mask("top", N).tobytes() + genome_to_pattern(g).mask("bottom", N).tobytes()
            for g in [*genomes, *near]]
    assert len(set(keys)) == len(keys)
    with pytest.raises(ValueError, match="share of the batch"):
        batch_designs(policy, model, meta, env, 16, seed=3, nearest=near, crosses=1.5)
    with pytest.raises(ValueError, match="share of the batch"):
        one_batch(policy, model, meta, [target], 16, crosses=-0.25)
    with pytest.raises(ValueError, match="shifts is a share of the batch"):
        one_batch(policy, model, meta, [target], 16, shifts=2)
    for genome, source in zip(genomes, sources):
        if source == "crossed library":  # a face of one of the nearest designs over another's other face
            tops, bottoms = [i for i, d in enumerate(near) if (d[0] == genome[0]).all()], \
                [i for i, d in enumerate(near) if (d[1] == genome[1]).all()]
            assert tops and bottoms and set(tops) != set(bottoms)
        if source == "shifted library":  # the best nearest design with one face moved a voxel: same directions
            changed = [f for f in range(2) if (genome[f] != near[0][f]).any()]
            assert len(changed) == 1
            moved = genome[changed[0]] - near[0][changed[0]]
            assert np.abs(moved).max() == 1 and (moved[:, :2] == moved[:, 2:]).all()
    rows = one_batch(policy, model, meta, [target, target], 16, seed=3)
    single = one_batch(policy, model, meta, [target], 1)[0]
    # The layout that made the target is among the candidates and is found exactly; a sheet settles as it does
    # in any batch, so the two targets' rows agree, and a batch of 1 is the policy's design.
    assert rows[0]["error"] < 1e-9 and rows[0]["source"] == "layout" and rows[0]["sheets"] == len(plain)
    assert rows[0]["design"] == rows[1]["design"]
    assert rows[0]["policy_error"] == pytest.approx(single["policy_error"], rel=1e-9)
    shot = one_shot(model, meta, [target])["rows"][0]
    assert single["sheets"] == 1 and single["policy_error"] == pytest.approx(shot["error"], rel=1e-9)
    assert single["error"] == min(single["policy_error"], single["library_error"])
    # The command line gives the best of a batch, and refuses a batch it cannot run.
    out = tmp_path / "batch.json"
    assert main(["design", "--policy", str(policy), "--target", target, "--batch", "16", "--seed", "3",
                 "--out", str(out)]) == 0
    assert "the best of one batch" in capsys.readouterr().out
    assert json.loads(out.read_text())["error"] < 1e-9
    for bad, message in ((["--batch", "0"], "at least 1"), (["--batch", "4", "--refine", "10", "--run", "r"],
                                                            "--batch is for the one-shot design")):
        assert main(["design", "--policy", str(policy), "--target", target, *bad]) == 2
        assert message in capsys.readouterr().err


def test_distill_adds_the_searchs_answers_to_the_library_and_resumes_exactly(imitated, tmp_path, monkeypatch):
    import shutil

    import optim.lockstep as lockstep
    from optim.distill import DistillConfig, DistillError, distill, distilled_path

    config = DistillConfig(targets=2, budget=32, population=16, checkpoint_s=1e-9)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for run in (whole, cut):
        shutil.copytree(imitated, run)
    with pytest.raises(DistillError, match="workers"):
        distill(whole / "model_seed0.zip", config, workers=-3, progress=False)
    with pytest.raises(DistillError, match="model_seed"):
        distill(whole / "config.json", config, progress=False)
    summary = distill(whole / "model_seed0.zip", config, progress=False)
    assert summary["distilled"] == 2 and summary["sheets"] == 2 * 32 + 2
    demos, _ = library_arrays(whole / "demos_seed0.npz")
    with np.load(distilled_path(whole / "model_seed0.zip")) as saved:
        shapes, genomes, source = saved["targets"], saved["genomes"], saved["source"]
    assert len(demos) == len(np.load(imitated / "demos_seed0.npz")["genomes"]) + 2
    assert list(source) == [0, 1] and not (whole / "distill_seed0.pkl").exists()
    card = json.loads((whole / "model_seed0.card.json").read_text())
    assert card["distilled"]["distilled"] == 2 and card["distilled"]["config"]["budget"] == 32
    # design looks the distilled shapes up with the demonstrations: a target that is one gets its design.
    np.save(tmp_path / "t.npy", shapes[1])
    found = design(whole / "model_seed0.zip", str(tmp_path / "t.npy"))
    assert found["library_error"] < 1e-6 and found["design"] == genome_to_pattern(genomes[1]).to_dict()
    # With keep, each search also gives its pool's next designs by rank, after its best.
    many = distill(_fresh(imitated, tmp_path / "many"), DistillConfig(targets=2, budget=32, population=16, keep=3),
                   progress=False)
    with np.load(tmp_path / "many" / "distilled_seed0.npz") as saved:
        assert many["distilled"] == len(saved["genomes"]) > 2 and np.all(np.diff(saved["source"]) >= 0)
        assert np.bincount(saved["source"]).max() <= 3
        firsts = [int(np.flatnonzero(saved["source"] == t)[0]) for t in (0, 1)]
        assert np.array_equal(saved["genomes"][firsts], genomes)
    # Killed after its first generation, a distillation resumes from its checkpoint and ends as the whole one.
    real = lockstep.generation
    calls = []

    def killed(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(lockstep, "generation", killed)
    with pytest.raises(KeyboardInterrupt):
        distill(cut / "model_seed0.zip", config, progress=False)
    monkeypatch.setattr(lockstep, "generation", real)
    assert (cut / "distill_seed0.pkl").exists() and not distilled_path(cut / "model_seed0.zip").exists()
    with pytest.raises(DistillError, match="--resume"):
        distill(cut / "model_seed0.zip", config, progress=False)
    with pytest.raises(DistillError, match="other settings"):
        distill(cut / "model_seed0.zip", DistillConfig(targets=3, budget=32, population=16), resume=True,
                progress=False)
    again = distill(cut / "model_seed0.zip", config, resume=True, progress=False)
    with np.load(distilled_path(cut / "model_seed0.zip")) as saved:
        assert np.array_equal(saved["genomes"], genomes) and np.allclose(saved["targets"], shapes, equal_nan=True)
    assert again["errors"] == summary["errors"] and again["sheets"] == summary["sheets"]
    # Once written, the library is kept unless asked to resume (which gives the summary) or the file is deleted.
    with pytest.raises(DistillError, match="distilled already"):
        distill(whole / "model_seed0.zip", config, progress=False)
    assert distill(whole / "model_seed0.zip", config, resume=True, progress=False)["errors"] == summary["errors"]
    with pytest.raises(DistillError, match="nothing to resume"):
        distill(_fresh(imitated, tmp_path / "fresh"), config, resume=True, progress=False)


def _fresh(imitated, run):
    import shutil

    shutil.copytree(imitated, run)
    return run / "model_seed0.zip"


@pytest.mark.parametrize("settings, match", [
    (dict(budget=8, population=16), "less than one generation"),
    (dict(families=("cylinder",)), "families"),
    (dict(targets=0), "targets"),
    (dict(seed=-1), "seed"),
])
def test_bad_distill_settings_are_a_clear_error(settings, match):
    from optim.distill import DistillConfig, DistillError

    with pytest.raises(DistillError, match=match):
        DistillConfig(**settings)
