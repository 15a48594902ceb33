"""FiberSheet-v0, its native vector env and the stable-baselines3 adapter (small sheets: the env, not the physics)."""

import pickle

import gymnasium
import numpy as np
import pytest

from envs import FiberSheetEnv, FiberSheetVectorEnv, TargetDistribution
from sim import RelaxConfig, SheetSpec
from sim.targets import TargetError

SMALL = dict(diameter=15)
FAST = RelaxConfig(ramp_steps=40, max_steps=200, check_every=50)  # for fuzzing: shapes need not settle


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
    return out, rewards, info


def test_registered_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("FiberSheet-v0", **SMALL)
    assert env.spec.max_episode_steps == 11
    check_env(env.unwrapped)
    assert isinstance(gymnasium.make("envs:FiberSheet-v0", **SMALL).unwrapped, FiberSheetEnv)


def test_registered_env_passes_stable_baselines3_checker():
    from stable_baselines3.common.env_checker import check_env

    check_env(gymnasium.make("FiberSheet-v0", **SMALL).unwrapped, warn=True)


def test_episode_places_2k_fibers_then_scores_the_design():
    env = gymnasium.make("FiberSheet-v0", **SMALL)
    obs, info = env.reset(seed=0)
    assert obs["remaining"] == 10 and obs["top"].sum() == 0 and info["error"] is None
    for step in range(10):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert term == (step == 9) and not trunc
        if step < 9:
            assert reward == 0.0 and info["error"] is None
    assert len(info["design"]["top"]) == 5 and len(info["design"]["bottom"]) == 5
    assert reward == pytest.approx(-info["error"]) and info["error"] > 0
    assert obs["remaining"] == 0


def test_box_and_discrete_actions_map_to_the_grid():
    env = FiberSheetEnv(**SMALL)
    env.reset(seed=0)
    assert env.decode(np.array([-1, 1, 0, -1], np.float32)) == (0, 14, 7, 0)
    denv = FiberSheetEnv(action_type="discrete", **SMALL)
    denv.reset(seed=0)
    assert denv.decode(np.array([3, 4, 5, 14])) == (3, 4, 5, 14)
    assert denv.action_space == gymnasium.spaces.MultiDiscrete([15, 15, 15, 15])


@pytest.mark.parametrize("action, message", [
    (np.zeros(3, np.float32), r"shape \(4,\)"),
    (np.array([0, np.nan, 0, 0], np.float32), "NaN"),
    (np.array([0, 1.5, 0, 0], np.float32), "outside the action space"),
])
def test_bad_actions_are_clear_errors(action, message):
    env = FiberSheetEnv(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)
    denv = FiberSheetEnv(action_type="discrete", **SMALL)
    denv.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action space"):
        denv.step(np.array([0, 15, 0, 0]))


def test_bad_targets_are_clear_errors():
    with pytest.raises(TargetError, match="unknown target 'hat'"):
        FiberSheetEnv(target="hat", **SMALL)
    with pytest.raises(TargetError, match=r"shape \(3, 3\), expected \(15, 15\)"):
        FiberSheetEnv(target=np.zeros((3, 3)), **SMALL)
    bad = np.zeros((15, 15))
    bad[7, 7] = np.nan
    with pytest.raises(TargetError, match="non-finite"):
        FiberSheetEnv(target=bad, **SMALL)


def test_a_users_target_is_scored_without_its_offset_and_tilt():
    from sim import FiberPattern, simulate
    from sim.targets import unit_coords

    design = FiberPattern(top=((0, 7, 14, 7),), bottom=((7, 0, 7, 14),))
    shape = simulate(design, spec=SheetSpec(diameter_voxels=15)).top[0]
    x, y = unit_coords(15)
    target = shape - 4e-3 + 1e-3 * x + 2e-3 * y  # its own zero and tilt, as a scan would have
    env = FiberSheetEnv(target=target, fibers_per_face=1, action_type="discrete", **SMALL)
    assert env.align == "plane" and FiberSheetEnv(**SMALL).align is None  # the paper's saddle: Eq. 1 as written
    assert FiberSheetEnv(target="distribution", **SMALL).align is None
    env.reset(seed=0)
    env.step(np.array([0, 7, 14, 7]))
    _, reward, term, _, info = env.step(np.array([7, 0, 7, 14]))
    assert term and reward == pytest.approx(0.0, abs=1e-6) and info["error"] == pytest.approx(0.0, abs=1e-6)
    literal = FiberSheetEnv(target=target, fibers_per_face=1, action_type="discrete", align=None, **SMALL)
    literal.reset(seed=0)
    literal.step(np.array([0, 7, 14, 7]))
    assert literal.step(np.array([7, 0, 7, 14]))[1] < -0.5  # the offset alone costs more than half
    with pytest.raises(ValueError, match="align must be"):
        FiberSheetEnv(align="tilt", **SMALL)


def test_same_seed_same_rollout_and_pickle_round_trip():
    env = FiberSheetEnv(target="distribution", **SMALL)
    actions = [np.random.default_rng(1).uniform(-1, 1, 4).astype(np.float32) for _ in range(10)]
    a = rollout(env, 5, actions)
    b = rollout(FiberSheetEnv(target="distribution", **SMALL), 5, actions)
    for x, y in zip(a[0], b[0]):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    assert a[1] == b[1]
    env.reset(seed=9)
    env.step(actions[0])
    clone = pickle.loads(pickle.dumps(env))
    for act in actions[1:]:
        o1, r1, *_ = env.step(act)
        o2, r2, *_ = clone.step(act)
        assert r1 == r2
        np.testing.assert_array_equal(o1["top"], o2["top"])


def test_delta_rewards_sum_to_the_drop_from_the_fiberless_error():
    env = FiberSheetEnv(reward="delta", fibers_per_face=2, **SMALL)
    env.reset(seed=0)
    start = env._error
    total = 0.0
    for a in np.random.default_rng(2).uniform(-1, 1, (4, 4)).astype(np.float32):
        _, r, term, _, info = env.step(a)
        total += r
        assert info["error"] is not None
    assert term and total == pytest.approx(start - info["error"])


def test_target_distribution_is_seeded_and_varied():
    dist = TargetDistribution(spec=SheetSpec(diameter_voxels=15), pool_size=4)
    first = [dist.sample(np.random.default_rng(3)) for _ in range(2)]
    np.testing.assert_array_equal(first[0][0], first[1][0])
    draws = [dist.sample(rng)[1]["family"] for rng in [np.random.default_rng(s) for s in range(30)]]
    assert set(draws) == {"saddle", "monkey_saddle", "design"}
    held = dist.held_out(5)
    again = dist.held_out(5)
    assert all((a == b)[np.isfinite(a)].all() for a, b in zip(held, again))
    assert all(h.shape == (15, 15) for h in held)


def test_make_vec_is_native_and_matches_single_envs():
    actions = np.random.default_rng(4).uniform(-1, 1, (12, 3, 4)).astype(np.float32)
    vec = gymnasium.make_vec("FiberSheet-v0", num_envs=3, target="distribution", **SMALL)
    assert isinstance(vec, FiberSheetVectorEnv)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    singles = [FiberSheetEnv(target="distribution", **SMALL) for _ in range(3)]
    obs, _ = vec.reset(seed=10)
    single_obs = [env.reset(seed=10 + i)[0] for i, env in enumerate(singles)]
    for i in range(3):
        np.testing.assert_array_equal(obs["target"][i], single_obs[i]["target"])
    for t in range(12):  # 10 steps end the first episodes; 2 more run into the autoreset ones
        obs, rewards, term, trunc, info = vec.step(actions[t])
        for i, env in enumerate(singles):
            o, r, te, tr, inf = env.step(actions[t, i])
            assert rewards[i] == pytest.approx(r, abs=1e-12) and term[i] == te
            if te:
                np.testing.assert_array_equal(info["final_obs"][i]["top"], o["top"])
                o, _ = env.reset()
            for key in o:
                np.testing.assert_array_equal(obs[key][i], o[key])


def test_vector_env_rejects_bad_action_batches():
    vec = FiberSheetVectorEnv(num_envs=2, **SMALL)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        vec.step(np.zeros((3, 4), np.float32))


def test_fuzz_10000_random_actions():
    vec = FiberSheetVectorEnv(num_envs=100, relax=FAST, **SMALL)
    obs, _ = vec.reset(seed=0)
    rng = np.random.default_rng(0)
    lengths, current = [], np.zeros(100, int)
    for _ in range(100):
        obs, rewards, term, trunc, info = vec.step(rng.uniform(-1, 1, (100, 4)).astype(np.float32))
        current += 1
        assert np.isfinite(rewards).all() and not trunc.any()
        for key in ("target", "top", "bottom"):
            assert np.isfinite(obs[key]).all() and vec.single_observation_space[key].contains(obs[key][0])
        lengths += current[term].tolist()
        current[term] = 0
    assert len(lengths) == 1000 and set(lengths) == {10}


def test_sb3_adapter_trains_ppo(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecEnv

    from envs.sb3 import SB3VecEnv

    venv = SB3VecEnv.make(4, **SMALL)
    assert isinstance(venv, VecEnv)
    obs = venv.reset()
    assert obs["target"].shape == (4, 225)
    model = PPO("MultiInputPolicy", venv, n_steps=20, batch_size=40, n_epochs=1, seed=0)
    model.set_logger(configure(str(tmp_path), []))  # SB3's own default makes a folder in the system's temp dir
    model.learn(200)
    venv.reset()
    for _ in range(10):
        obs, rewards, dones, infos = venv.step(np.zeros((4, 4), np.float32))
    assert dones.all() and all("terminal_observation" in i and i["error"] is not None for i in infos)
    assert all(i["terminal_observation"]["remaining"] == 0 for i in infos) and (obs["remaining"] == 10).all()


def test_render_shows_target_fibers_and_shape():
    env = FiberSheetEnv(render_mode="rgb_array", fibers_per_face=1, **SMALL)
    env.reset(seed=0)
    before = env.render()
    env.step(np.array([-1, 0, 1, 0], np.float32))
    env.step(np.array([0, -1, 0, 1], np.float32))
    after = env.render()
    assert before.ndim == 3 and before.shape[2] == 3 and before.dtype == np.uint8
    assert after.shape[1] > before.shape[1]  # a third panel with the simulated shape


def test_vector_env_draws_from_one_shared_distribution():
    vec = FiberSheetVectorEnv(num_envs=3, target="distribution", **SMALL)
    assert all(env.distribution is vec.envs[0].distribution for env in vec.envs)


def test_snapshot_restores_episodes_in_progress_exactly():
    """What an exact training checkpoint rests on: the episodes and their random streams come back as they were."""
    dist = TargetDistribution(spec=SheetSpec(diameter_voxels=15), pool_size=4)
    vec = FiberSheetVectorEnv(num_envs=2, target=dist, relax=FAST, **SMALL)
    vec.reset(seed=5)
    actions = np.random.default_rng(1).uniform(-1, 1, (12, 2, 4)).astype(np.float32)
    for a in actions[:4]:
        vec.advance(a)
    snap = pickle.loads(pickle.dumps(vec.snapshot()))

    def rest():  # past the end of the first episodes, so the next targets are drawn too
        return [vec.advance(a) for a in actions[4:]]

    first = rest()
    vec.restore(snap)
    for (o1, r1, t1, _), (o2, r2, t2, _) in zip(first, rest()):
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(t1, t2)
        for key in o1:
            np.testing.assert_array_equal(o1[key], o2[key])
    assert first[5][2].all()  # the episodes did end on the way


def test_held_out_set_is_fixed_and_holds_kinds_never_trained_on():
    from envs.held_out import ANALYTIC, FAMILIES, held_out_set
    from envs.targets import FAMILIES as TRAINING_FAMILIES
    from sim.grid import disc_mask
    from sim.metrics import plane_basis, remove_plane
    from sim.targets import saddle

    spec = SheetSpec(diameter_voxels=15)
    held, again = held_out_set(spec, per_family=1), held_out_set(spec, per_family=1)
    assert [t.family for t in held] == list(FAMILIES) and [t.name for t in held][0] == "saddle-0"
    for a, b in zip(held, again):
        np.testing.assert_array_equal(a.heights, b.heights)
    assert set(ANALYTIC) & set(TRAINING_FAMILIES) == set()
    ref = saddle(spec)
    span = np.nanmax(ref) - np.nanmin(ref)
    inside = disc_mask(15)
    for t in held:
        assert np.isfinite(t.heights[inside]).all() and np.isnan(t.heights[~inside]).all()
        if t.family in ANALYTIC:  # no plane of their own, and as deep as the training shapes
            flat = t.heights[inside]
            np.testing.assert_allclose(remove_plane(flat, plane_basis(15, inside)), flat, atol=1e-12)
            assert 0.5 * span <= flat.max() - flat.min() <= span + 1e-12
    # The held-out designs come from a pool of their own seed, not the training pool's.
    assert held[2].params["pool_seed"] != TargetDistribution().pool_seed
    with pytest.raises(ValueError, match="per_family"):
        held_out_set(spec, per_family=0)
