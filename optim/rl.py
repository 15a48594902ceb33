"""Reinforcement learning on FiberSheet-v0 with stable-baselines3, through the native vector env.

``train`` runs PPO (default) or SAC on the batched simulator (``envs.sb3.SB3VecEnv``), logs to TensorBoard
(``tensorboard_log``), saves a checkpoint every ``checkpoint_every`` sheets with the run's own bookkeeping,
and resumes from the latest one. Every simulated sheet counts against the budget: one per episode.
``design`` loads a trained policy and designs for a target in one deterministic episode.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.targets import alignment_for, scoring


class PolicyError(ValueError):
    """A policy file that is missing, unreadable or made for another sheet or action space."""


def _algo(name):
    from stable_baselines3 import PPO, SAC

    algos = {"ppo": PPO, "sac": SAC}
    if name not in algos:
        raise ValueError(f"unknown algorithm {name!r}; choose ppo or sac")
    return algos[name]


def _callback(out: Path, state: dict, budget: int, checkpoint_every: int, model_path: Path, progress: bool,
              label: str = ""):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class Tracker(BaseCallback):
        """Records each finished episode's design and error, checkpoints, and stops at the budget."""

        def _on_training_start(self):
            self.bar = tqdm(total=budget, initial=state["sheets"], desc=f"{label}seed {state['trial']} sheets",
                            disable=not progress)

        def _on_training_end(self):
            self.bar.close()

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if not done:
                    continue
                state["sheets"] += 1
                err = info.get("error")
                err = float("inf") if err is None else float(err)
                if err < state["best_error"]:
                    state["best_error"], state["best_design"] = err, info["design"]
                state["history"].append({"trial": state["trial"], "generation": state["sheets"],
                                         "best_error": state["best_error"], "mean_error": err,
                                         "evaluations": state["sheets"], "trial_evaluations": state["sheets"]})
                self.bar.update(1)
                self.bar.set_postfix(best=f"{state['best_error']:.2%}")
                self.logger.record("fibersheet/best_error", state["best_error"])
                self.logger.record("fibersheet/episode_error", err)
                if state["sheets"] % checkpoint_every == 0:
                    save(self.model, state, out, model_path)
            return state["sheets"] < budget

    return Tracker()


def save(model, state, out: Path, model_path: Path):
    model.save(model_path.with_suffix(".partial.zip"))
    os.replace(model_path.with_suffix(".partial.zip"), model_path)
    tmp = out / "rl_state.json.partial"
    tmp.write_text(json.dumps(state))
    os.replace(tmp, out / "rl_state.json")


def train(out, target="saddle", *, budget: int, seeds: int = 1, fibers_per_face: int = 5, algo: str = "ppo",
          spec: SheetSpec = SheetSpec(), relax: RelaxConfig = RelaxConfig(), device: str = "cpu",
          num_envs: int = 8, resume: bool = False, checkpoint_every: int = 64, progress: bool = True,
          label: str | None = None, first_seed: int = 0) -> dict:
    """Train ``seeds`` policies (seeds first_seed .. first_seed + seeds - 1), each on ``budget`` simulated sheets;
    returns a best.json summary. A policy depends on its seed alone, not on the seeds trained before it.

    label: what the progress bars say is running, before the seed (default: the algorithm's name)."""
    from envs.sb3 import SB3VecEnv
    from envs.targets import TargetDistribution

    out = Path(out)
    if budget < 1:
        raise ValueError(f"budget must be at least one sheet, got {budget}")
    if out.exists() and any(out.iterdir()) and not resume:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    cls = _algo(algo)
    out.mkdir(parents=True, exist_ok=True)
    # As the env picks it: the distribution's shapes are the simulator's own, scored by the literal Eq. 1.
    drawn = isinstance(target, TargetDistribution) or (isinstance(target, str) and target == "distribution")
    align = None if drawn else alignment_for(target)
    meta = {"algo": algo, "target": str(target), "fibers_per_face": fibers_per_face,
            "diameter_voxels": spec.diameter_voxels, "sheet": spec.to_dict(), "budget": budget, "seeds": seeds,
            "first_seed": first_seed, "scoring": scoring(align)}
    (out / "config.json").write_text(json.dumps(meta, indent=1))
    designs, history = [], []
    steps_per_episode = 2 * fibers_per_face
    for seed in range(first_seed, first_seed + seeds):
        model_path = out / f"model_seed{seed}.zip"
        state_path = out / "rl_state.json"
        state = {"trial": seed, "sheets": 0, "best_error": float("inf"), "best_design": None, "history": []}
        # All episodes run in lockstep and end together: a divisor of the budget ends exactly on it.
        n_envs = max(d for d in range(1, min(num_envs, budget) + 1) if budget % d == 0)
        venv = SB3VecEnv.make(n_envs, target=target, fibers_per_face=fibers_per_face, spec=spec, relax=relax,
                              device=device)
        venv.seed(seed)
        if (resume and model_path.exists() and state_path.exists()
                and json.loads(state_path.read_text())["trial"] == seed):
            state = json.loads(state_path.read_text())
            model = cls.load(model_path, env=venv, device="cpu")
        elif resume and (out / f"model_seed{seed}.done").exists():
            done = json.loads((out / f"model_seed{seed}.done").read_text())
            designs.append(done["design"])
            history += done["history"]
            continue
        else:
            kwargs = dict(n_steps=steps_per_episode * 2, batch_size=steps_per_episode * 2 * n_envs // 2,
                          n_epochs=4) if algo == "ppo" else dict(learning_starts=steps_per_episode * n_envs)
            model = cls("MultiInputPolicy", venv, seed=seed, tensorboard_log=str(out / "tb"), device="cpu",
                        verbose=0, **kwargs)
        remaining = max(0, budget - state["sheets"]) * steps_per_episode
        t0 = time.perf_counter()
        if remaining:
            model.learn(total_timesteps=remaining + steps_per_episode * n_envs * 4,
                        callback=_callback(out, state, budget, checkpoint_every, model_path, progress,
                                           f"{label or algo} "),
                        reset_num_timesteps=not resume, tb_log_name=f"{algo}_seed{seed}")
        save(model, state, out, model_path)
        design = {"trial": seed, "error": state["best_error"], **(state["best_design"] or {"top": [], "bottom": []}),
                  "train_wall_s": time.perf_counter() - t0}
        (out / f"model_seed{seed}.done").write_text(json.dumps({"design": design, "history": state["history"]}))
        designs.append(design)
        history += state["history"]
    (out / "history.json").write_text(json.dumps(history))
    best = int(np.argmin([d["error"] for d in designs]))
    summary = {"method": algo, "best_trial": best, "best_error": designs[best]["error"],
               "evaluations": int(sum(1 for _ in history)), "designs": designs, "align": align,
               "sheet": spec.to_dict()}
    (out / "best.json").write_text(json.dumps(summary, indent=1))
    return summary


def load_policy(path):
    """(model, metadata) from a model_seed*.zip written by ``train`` (its config.json beside it)."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"{path}: no such policy file")
    meta_path = path.parent / "config.json"
    if not meta_path.exists():
        raise PolicyError(f"{path}: no config.json beside it; pass a model saved by 'fibersheet train'")
    meta = json.loads(meta_path.read_text())
    try:
        model = _algo(meta.get("algo", "ppo")).load(path, device="cpu")
    except Exception as exc:  # SB3 raises many kinds on a bad zip
        raise PolicyError(f"{path}: not a stable-baselines3 policy ({type(exc).__name__}: {exc})") from None
    return model, meta


def design(policy_path, target, *, device: str = "cpu", relax: RelaxConfig = RelaxConfig()) -> dict:
    """One deterministic episode of the policy for ``target``: the design, its error, and the time taken."""
    from envs import FiberSheetEnv

    model, meta = load_policy(policy_path)
    # config.json's diameter_voxels decides the grid (older policies record only that); "sheet" the rest.
    sheet = {**meta.get("sheet", {}), "diameter_voxels": meta["diameter_voxels"]}
    env = FiberSheetEnv(target=target, fibers_per_face=meta["fibers_per_face"], spec=sheet, relax=relax,
                        device=device)
    if model.observation_space != env.observation_space or model.action_space != env.action_space:
        raise PolicyError(f"{policy_path}: the policy was trained for another sheet or action space "
                          f"({model.observation_space} vs {env.observation_space})")
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(2 * meta["fibers_per_face"] - 1):
        action, _ = model.predict(obs, deterministic=True)
        env.place(action)
        obs = env.observation()
    action, _ = model.predict(obs, deterministic=True)
    design_s = time.perf_counter() - t0
    obs, reward, terminated, _, info = env.step(action)
    out = {"error": info["error"], "design": info["design"], "design_s": design_s,
           "total_s": time.perf_counter() - t0, "converged": info["converged"], "align": env.align,
           "sheet": env.spec_sheet.to_dict()}
    if env.align is not None and env._shape is not None:  # a user's target: the literal Eq. 1 beside it
        from sim.metrics import simulation_error

        out["error_eq1"] = float(simulation_error(env._shape, env.target))
    return out
