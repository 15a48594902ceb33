"""SB3VecEnv: stable-baselines3's VecEnv interface over FiberSheetVectorEnv, so SB3 trains on the batched
simulator instead of N processes. Follows SB3's conventions: ``reset()`` returns observations only,
finished episodes are reset at once, and their last observation is in ``info["terminal_observation"]``."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .vector import FiberSheetVectorEnv


class SB3VecEnv(VecEnv):
    def __init__(self, vector_env: FiberSheetVectorEnv):
        self.venv = vector_env
        super().__init__(vector_env.num_envs, vector_env.single_observation_space, vector_env.single_action_space)
        self._actions = None

    @classmethod
    def make(cls, num_envs: int, **kwargs) -> SB3VecEnv:
        return cls(FiberSheetVectorEnv(num_envs=num_envs, **kwargs))

    def reset(self):
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rewards, terminated, truncated = self.venv.advance(self._actions)
        dones = terminated | truncated
        out = []
        for i, env_info in enumerate(self.venv.env_infos):
            info = {k: v for k, v in env_info.items() if k not in ("final_obs", "final_info")}
            if dones[i]:
                info.update(env_info["final_info"])  # the finished episode's error and design
                info["terminal_observation"] = env_info["final_obs"]
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            out.append(info)
        return obs, rewards.astype(np.float32), dones, out

    def snapshot(self) -> list[dict]:
        return self.venv.snapshot()

    def restore(self, snaps: list[dict]):
        """Put every episode back as ``snapshot`` found it; returns the observations (what SB3 keeps as its
        last observation)."""
        return self.venv.restore(snaps)

    def close(self):
        self.venv.close()

    def _envs(self, indices):
        return [self.venv.envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name, indices=None):
        return [getattr(env, attr_name) for env in self._envs(indices)]

    def set_attr(self, attr_name, value, indices=None):
        for env in self._envs(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._envs(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._envs(indices)]

    def get_images(self):
        return [env.render() for env in self.venv.envs]
