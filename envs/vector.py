"""FiberSheetVectorEnv: N FiberSheet episodes side by side, all sheets that finish on a step in one simulation."""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, create_empty_array

from sim import simulate

from .fiber_sheet import FiberSheetEnv


class FiberSheetVectorEnv(VectorEnv):
    """``num_envs`` FiberSheetEnv episodes; accepts the same keyword arguments as ``FiberSheetEnv``.

    Each sub-episode keeps its own state and random stream (``reset(seed=s)`` seeds episode i with s + i,
    as Gymnasium's own vector envs do), so N single envs and this env with N give the same observations
    and rewards. Autoreset is ``SAME_STEP``: an episode that ends is reset at once; the returned
    observation is the new episode's first, and ``info["final_obs"]``/``info["final_info"]`` hold the last.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, num_envs: int = 1, **kwargs):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        kwargs.pop("max_episode_steps", None)
        first = FiberSheetEnv(**kwargs)
        if first.distribution is not None:  # one distribution for all: its pool of shapes is simulated once
            kwargs["target"] = first.distribution
        self.envs = [first] + [FiberSheetEnv(**kwargs) for _ in range(num_envs - 1)]
        self.num_envs = num_envs
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = first.render_mode
        self._obs = create_empty_array(self.single_observation_space, num_envs)

    def _observations(self, obs_list):
        for i, o in enumerate(obs_list):
            for key, value in o.items():
                self._obs[key][i] = value
        return {k: v.copy() for k, v in self._obs.items()}

    def reset(self, *, seed=None, options=None):
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} envs")
        infos = {}
        obs = []
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            o, info = env.reset(seed=s, options=options)
            obs.append(o)
            infos = self._add_info(infos, info, i)
        return self._observations(obs), infos

    def step(self, actions):
        obs, rewards, terminated, truncated = self.advance(actions)
        infos = {}
        for i, info in enumerate(self.env_infos):
            infos = self._add_info(infos, info, i)
        return obs, rewards, terminated, truncated, infos

    def advance(self, actions):
        """``step`` without Gymnasium's batched info dict: (obs, rewards, terminated, truncated); the infos are
        left in ``env_infos``, one plain dict per episode (what the SB3 adapter reads)."""
        actions = np.asarray(actions)
        expected = (self.num_envs,) + self.single_action_space.shape
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected}, got {actions.shape}")
        fibers = self.envs[0].decode_batch(actions)
        needs = [env.add_fiber(tuple(f.tolist())) for env, f in zip(self.envs, fibers)]
        todo = [i for i, need in enumerate(needs) if need]
        shapes = {}
        if todo:
            first = self.envs[0]
            result = simulate([self.envs[i].pattern() for i in todo], spec=first.spec_sheet, config=first.relax,
                              device=first.device)
            shapes = {i: (result.top[k], bool(result.diverged[k]), bool(result.converged[k]))
                      for k, i in enumerate(todo)}
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        obs = []
        self.env_infos = []
        for i, env in enumerate(self.envs):
            heights, diverged, converged = shapes.get(i, (None, False, False))
            rewards[i], terminated[i], info = env.finish(heights, diverged, converged)
            if terminated[i]:
                final = {"final_obs": env.observation(), "final_info": info}
                env.begin()
                o, info = env.observation(copy=False), {**env._info(converged=False), **final}
            else:
                o = env.observation(copy=False)
            obs.append(o)
            self.env_infos.append(info)
        return self._observations(obs), rewards, terminated, truncated

    def snapshot(self) -> list[dict]:
        """Each episode's state (``FiberSheetEnv.snapshot``), for an exact checkpoint."""
        return [env.snapshot() for env in self.envs]

    def restore(self, snaps: list[dict]):
        if len(snaps) != self.num_envs:
            raise ValueError(f"a snapshot of {len(snaps)} episodes cannot restore {self.num_envs}")
        for env, snap in zip(self.envs, snaps):
            env.restore(snap)
        return self._observations([env.observation(copy=False) for env in self.envs])

    def render(self):
        return tuple(env.render() for env in self.envs)
