"""FiberSheetVectorEnv: N FiberSheet episodes side by side, all sheets that finish on a step in one simulation."""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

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
        self.envs = [FiberSheetEnv(**kwargs) for _ in range(num_envs)]
        first = self.envs[0]
        self.num_envs = num_envs
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = first.render_mode
        self._obs = create_empty_array(self.single_observation_space, num_envs)

    def _observations(self, obs_list):
        self._obs = concatenate(self.single_observation_space, obs_list, self._obs)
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
        actions = np.asarray(actions)
        expected = (self.num_envs,) + self.single_action_space.shape
        if actions.shape != expected:
            raise ValueError(f"actions must have shape {expected}, got {actions.shape}")
        needs = [env.place(a) for env, a in zip(self.envs, actions)]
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
        infos, obs = {}, []
        self.env_infos = []  # the same infos, one plain dict per episode (for the SB3 adapter)
        for i, env in enumerate(self.envs):
            heights, diverged, converged = shapes.get(i, (None, False, False))
            rewards[i], terminated[i], info = env.finish(heights, diverged, converged)
            o = env.observation()
            if terminated[i]:
                final = {"final_obs": o, "final_info": info}
                env.begin()
                o, info = env.observation(), {**env._info(converged=False), **final}
            obs.append(o)
            self.env_infos.append(info)
            infos = self._add_info(infos, info, i)
        return self._observations(obs), rewards, terminated, truncated, infos

    def render(self):
        return tuple(env.render() for env in self.envs)
