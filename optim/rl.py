"""Reinforcement learning on FiberSheet-v0 with stable-baselines3, through the native vector env.

``train`` runs PPO (default) or SAC on the batched simulator (``envs.sb3.SB3VecEnv``): ``num_envs`` episodes
side by side, the sheets that finish on a step simulated as one batch. The policy sees the observation's grids
through a CNN (``optim.policy.GridCNN``) unless ``policy_net="mlp"``. Training goes in rollouts of
``episodes_per_rollout`` episodes per env, each followed by an update; the budget of simulated sheets is
rounded down to whole rollouts, so it is never exceeded and every sheet simulated is trained on.

After every ``checkpoint_every`` sheets (at the end of a rollout) the checkpoint holds all that the rest of
the run depends on: the model with its optimizer, SAC's replay buffer, every episode's state and random
stream, and the random states of numpy, Python and torch. A run killed at any point resumes from it and
ends exactly as an uninterrupted one; a finished run resumed with a larger budget trains on from where it
stopped.

Run folder:
    config.json               the settings: RLConfig, sheet, target, budget, seeds, scoring
    model_seed{s}.zip         the policy (stable-baselines3), rewritten at every checkpoint
    model_seed{s}.card.json   its model card: what it was trained on and for how long, its held-out error
    demos_seed{s}.npz         with imitation: the simulated demonstrations, also the library ``design`` looks in
    imitation_seed{s}.pt      with imitation: the imitation's checkpoint
    masks_seed{s}.pt          with imitation and a mask net (``optim.masks``): the net and its checkpoint
    checkpoint_seed{s}.pkl    the exact training state
    history.json              per rollout: sheets so far, the rollout's mean and median episode error, the best
    best.json                 the best design each seed met in training
    tb/                       TensorBoard: sheets_seed{s}/ (episode error and held-out error against sheets
                              simulated), {algo}_seed{s}_1/ (stable-baselines3's losses against env steps)
"""

from __future__ import annotations

import io
import json
import os
import pickle
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.targets import alignment_for, scoring

from .run import RunError, read_pickle, write_json
from .run import save_checkpoint as write_pickle
from .tb import ScalarWriter

ALGOS = ("ppo", "sac")
REWARDS = ("final", "delta")
ACTIONS = ("box", "discrete")


def algo_class(name):
    from stable_baselines3 import PPO, SAC

    algos = {"ppo": PPO, "sac": SAC}
    if name not in algos:
        raise ValueError(f"unknown algorithm {name!r}; choose ppo or sac")
    return algos[name]


@dataclass(frozen=True, kw_only=True)
class RLConfig:
    """How a policy learns. num_envs: episodes side by side (one batch of sheets per simulation);
    episodes_per_rollout: episodes per env between updates; minibatches: PPO's minibatches per epoch;
    log_std_init: the starting log standard deviation of Box actions (in [-1, 1] units); pool_size: random
    designs simulated for the distribution's design family; checkpoint_every, eval_every: sheets between
    checkpoints and between held-out evaluations (0: at the end only), each rounded up to whole rollouts;
    held_out_per_family, held_out_seed: the held-out set (``envs.held_out``) of the model card;
    policy_device: where the network trains ("auto": the GPU when the simulator runs on one)."""

    algo: str = "ppo"
    policy_net: str = "cnn"
    reward: str = "final"
    action: str = "box"
    num_envs: int = 8
    episodes_per_rollout: int = 2
    n_epochs: int = 5
    minibatches: int = 4
    learning_rate: float = 3e-4
    gamma: float = 1.0
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    log_std_init: float = -0.5
    pool_size: int = 64
    checkpoint_every: int = 512
    eval_every: int = 0
    held_out_per_family: int = 2
    held_out_seed: int = 2024
    policy_device: str = "auto"

    def __post_init__(self):
        from .policy import POLICY_NETS

        for name, allowed in (("algo", ALGOS), ("reward", REWARDS), ("action", ACTIONS), ("policy_net", POLICY_NETS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.algo == "sac" and self.action != "box":
            raise ValueError("SAC needs continuous actions: use action box (or algo ppo for discrete actions)")
        for name in ("num_envs", "episodes_per_rollout", "n_epochs", "minibatches", "pool_size", "checkpoint_every",
                     "held_out_per_family"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not isinstance(self.eval_every, int) or self.eval_every < 0:
            raise ValueError(f"eval_every must be a whole number of sheets (0: at the end only), "
                             f"got {self.eval_every!r}")
        if not (self.learning_rate > 0 and 0 < self.gamma <= 1 and 0 < self.gae_lambda <= 1 and self.ent_coef >= 0):
            raise ValueError("learning_rate must be positive, gamma and gae_lambda in (0, 1], ent_coef >= 0")
        if self.policy_device not in ("auto", "cpu") and not self.policy_device.startswith("cuda"):
            raise ValueError(f"policy_device must be auto, cpu or cuda[:N], got {self.policy_device!r}")

    def to_dict(self) -> dict:
        return asdict(self)


# Settings a run may change when it resumes: they decide when it saves and measures, not what it learns.
RESUMABLE = ("checkpoint_every", "eval_every", "held_out_per_family", "held_out_seed", "policy_device")


def sheets_per_episode(config: RLConfig, fibers_per_face: int) -> int:
    """One sheet an episode, or one per fiber placed when every step is simulated (delta rewards)."""
    return 2 * fibers_per_face if config.reward == "delta" else 1


def rollout_plan(budget: int, fibers_per_face: int, config: RLConfig, shape: tuple[int, int] | None = None) -> dict:
    """How ``budget`` sheets are spent: envs side by side, episodes per env per rollout, rollouts, sheets.

    shape: (num_envs, episodes_per_rollout) of a run being resumed, which must not change."""
    spe = sheets_per_episode(config, fibers_per_face)
    episodes = budget // spe
    if episodes < 1:
        raise ValueError(f"budget {budget} is below one episode ({spe} sheets with reward {config.reward})")
    if shape is None:
        n_envs = min(config.num_envs, episodes)
        per_env = max(1, min(config.episodes_per_rollout, episodes // n_envs))
    else:
        n_envs, per_env = shape
    per_rollout = n_envs * per_env * spe
    rollouts = budget // per_rollout
    return {"num_envs": n_envs, "episodes_per_rollout": per_env, "sheets_per_episode": spe, "rollouts": rollouts,
            "sheets_per_rollout": per_rollout, "sheets": rollouts * per_rollout}


def _policy_device(config: RLConfig, device: str) -> str:
    from .masks import torch_device

    return torch_device(device) if config.policy_device == "auto" else config.policy_device


def _new_model(config: RLConfig, venv, plan: dict, k: int, budget: int, seed: int, policy_device: str):
    from .policy import policy_kwargs

    cls = algo_class(config.algo)
    steps = 2 * k * plan["episodes_per_rollout"]
    kwargs = dict(learning_rate=config.learning_rate, gamma=config.gamma, seed=seed, device=policy_device, verbose=0,
                  policy_kwargs=policy_kwargs(config.policy_net, config.algo, config.action, config.log_std_init))
    if config.algo == "ppo":
        size = steps * plan["num_envs"]
        parts = max(d for d in range(1, min(config.minibatches, size // 2) + 1) if size % d == 0)
        kwargs.update(n_steps=steps, batch_size=size // parts, n_epochs=config.n_epochs, gae_lambda=config.gae_lambda,
                      ent_coef=config.ent_coef)
    else:
        # The replay buffer holds every transition of the budget, and the first episode of each env is random.
        kwargs.update(learning_starts=2 * k * plan["num_envs"], buffer_size=min(1_000_000, 2 * k * (budget + 1)),
                      ent_coef="auto" if config.ent_coef == 0 else config.ent_coef)
    return cls("MultiInputPolicy", venv, **kwargs)


def _rng_states() -> dict:
    import torch

    return {"numpy": np.random.get_state(), "python": random.getstate(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def _set_rng_states(states: dict):
    import torch

    np.random.set_state(states["numpy"])
    random.setstate(states["python"])
    torch.set_rng_state(states["torch"])
    if states["cuda"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def save_checkpoint(path: Path, model, venv, progress: dict):
    """Everything the rest of a seed's training depends on, in one file replaced atomically."""
    buffer = io.BytesIO()
    model.save(buffer)
    state = {"model": buffer.getvalue(), "envs": venv.snapshot(), "rng": _rng_states(),
             "action_space_rng": model.action_space.np_random.bit_generator.state,
             "last_episode_starts": model._last_episode_starts, "progress": progress,
             "replay_buffer": pickle.dumps(model.replay_buffer) if hasattr(model, "replay_buffer") else None}
    write_pickle(path, state)


def read_checkpoint(path: Path) -> dict:
    """What ``save_checkpoint`` wrote to ``path``, or a RunError if it is not a training checkpoint."""
    state = read_pickle(path)
    if not isinstance(state, dict) or "progress" not in state:
        raise RunError(f"{path} is not a training checkpoint; start again in a new --out, without --resume")
    return state


def restore_checkpoint(state: dict, config: RLConfig, venv, policy_device: str):
    """(model, progress) from a ``read_checkpoint`` state, the envs and random states restored."""
    model = algo_class(config.algo).load(io.BytesIO(state["model"]), env=venv, device=policy_device)
    if state["replay_buffer"] is not None:
        model.replay_buffer = pickle.loads(state["replay_buffer"])
    model._last_obs = venv.restore(state["envs"])
    model._last_episode_starts = state["last_episode_starts"]
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    _set_rng_states(state["rng"])
    return model, state["progress"]


def _tracker(progress: dict, spe: int, bar):
    """An SB3 callback that counts finished episodes, their errors and the best design met."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Tracker(BaseCallback):
        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if not done:
                    continue
                progress["sheets"] += spe
                err = info.get("error")
                err = float("inf") if err is None or info.get("diverged") else float(err)
                progress["rollout_errors"].append(err)
                if err < progress["best_error"]:
                    progress["best_error"], progress["best_design"] = err, info["design"]
                bar.update(spe)
                bar.set_postfix(best=f"{progress['best_error']:.2%}", refresh=False)
            return True

    return Tracker()


def train(out, target="saddle", *, budget: int, seeds: int = 1, fibers_per_face: int = 5,
          config: RLConfig = RLConfig(), spec: SheetSpec = SheetSpec(), relax: RelaxConfig = RelaxConfig(),
          device: str = "cpu", resume: bool = False, progress: bool = True, label: str | None = None,
          first_seed: int = 0, imitation=None, masks=None) -> dict:
    """Train ``seeds`` policies (seeds first_seed .. first_seed + seeds - 1), each on up to ``budget`` simulated
    sheets; a policy depends on its seed alone, not on the seeds trained before it. Returns best.json's
    summary. target: a named target, a .npy path, or "distribution" (``envs.TargetDistribution``, the setting
    for a designer of unseen targets). label: what the progress bars say is running (default: the algorithm).
    imitation: an ``optim.imitation.ImitationConfig`` to start each policy by imitating that many simulated random
    designs (hindsight demonstrations) before reinforcement learning; their sheets come on top of ``budget``.
    masks: with imitation, an ``optim.masks.MaskConfig`` to train a mask net on the same demonstrations
    (masks_seed{s}.pt), whose decodes ``design --refine`` adds to the policy's start."""
    from envs.targets import TargetDistribution

    out = Path(out)
    if not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget must be at least one sheet, got {budget!r}")
    drawn = isinstance(target, str) and target == "distribution"
    # As the env scores them: the distribution's shapes are the simulator's own, scored by the literal Eq. 1.
    align = None if drawn else alignment_for(target)
    meta = {"algo": config.algo, "target": str(target), "fibers_per_face": fibers_per_face,
            "diameter_voxels": spec.diameter_voxels, "sheet": spec.to_dict(), "budget": budget, "seeds": seeds,
            "first_seed": first_seed, "scoring": scoring(align), "rl": config.to_dict(), "relax": relax.to_dict(),
            "imitation": None if imitation is None else imitation.to_dict(),
            "masks": None if imitation is None or masks is None or masks.epochs == 0 else masks.to_dict(),
            "device": device}
    if resume and (out / "config.json").exists():
        saved = json.loads((out / "config.json").read_text())
        diff = [k for k in ("algo", "target", "fibers_per_face", "sheet", "scoring", "relax")
                if saved.get(k) != meta[k]]
        diff += [k for k in ("imitation", "masks") if timeless(saved.get(k)) != timeless(meta[k])]
        diff += [f"rl.{k}" for k, v in saved.get("rl", {}).items() if k not in RESUMABLE and meta["rl"].get(k) != v]
        if diff:
            raise ValueError(f"{out}: --resume with different settings ({', '.join(diff)}) than the training was "
                             "started with")
    elif not resume and out.exists() and any(out.iterdir()):
        # (With resume and no config.json yet, the folder holds only what a comparison's cell wrote first.)
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    rollout_plan(budget, fibers_per_face, config)  # a budget below one episode fails before anything is written
    env_target = target
    if drawn:
        env_target = TargetDistribution(spec=spec, fibers_per_face=fibers_per_face, pool_size=config.pool_size,
                                        relax=relax, device=device)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", meta)
    from .policy import one_torch_thread

    designs, history, sheets = [], [], 0
    with one_torch_thread():
        for seed in range(first_seed, first_seed + seeds):
            design, rows, done = _train_seed(out, seed, env_target, budget, fibers_per_face, config, spec, relax,
                                             device, meta, progress, label or config.algo, imitation, masks)
            designs.append(design)
            history += rows
            sheets += done
    write_json(out / "history.json", history)
    best = int(np.argmin([d["error"] for d in designs]))
    summary = {"method": config.algo, "best_trial": best, "best_error": designs[best]["error"],
               "evaluations": sheets, "designs": designs, "align": align,
               "sheet": spec.to_dict()}
    write_json(out / "best.json", summary)
    return summary


def timeless(settings: dict | None) -> dict | None:
    """A phase's settings less its time limit, which says how far it may go on this machine, not what it
    learns: a resume may change it."""
    return settings if settings is None else {k: v for k, v in settings.items() if k != "time_limit_s"}


def _train_seed(out: Path, seed: int, target, budget: int, k: int, config: RLConfig, spec: SheetSpec,
                relax: RelaxConfig, device: str, meta: dict, progress: bool, label: str, imitation=None,
                masks=None):
    from stable_baselines3.common.logger import configure
    from tqdm import tqdm

    from envs.sb3 import SB3VecEnv

    from .amortized import ModelCard

    ckpt, model_path = out / f"checkpoint_seed{seed}.pkl", out / f"model_seed{seed}.zip"
    policy_device = _policy_device(config, device)
    saved = read_checkpoint(ckpt) if ckpt.exists() else None
    plan = rollout_plan(budget, k, config, None if saved is None else tuple(saved["progress"]["shape"]))
    venv = SB3VecEnv.make(plan["num_envs"], target=target, fibers_per_face=k, action_type=config.action,
                          reward=config.reward, spec=spec, relax=relax, device=device)
    if saved is not None:
        model, state = restore_checkpoint(saved, config, venv, policy_device)
    else:
        model = _new_model(config, venv, plan, k, budget, seed, policy_device)
        state = {"trial": seed, "shape": [plan["num_envs"], plan["episodes_per_rollout"]], "sheets": 0,
                 "rollouts": 0, "best_error": float("inf"), "best_design": None, "history": [], "evals": [],
                 "train_s": 0.0}
    model.set_logger(configure(str(out / "tb" / f"{config.algo}_seed{seed}_1"), ["tensorboard"]))
    writer = ScalarWriter(out / "tb" / f"sheets_seed{seed}")
    card = ModelCard(out, seed, target, k, config, spec, relax, device, meta, plan)
    steps = 2 * k * plan["episodes_per_rollout"] * plan["num_envs"]
    if imitation is not None and "imitation" not in state:
        state["imitation"] = _imitate(out, seed, model, venv, k, config, spec, relax, device, imitation, writer,
                                      progress)
        result = card.evaluate(model)
        state["evals"].append({**result["summary"], "sheets": 0, "after": "imitation"})
        writer.add_scalar(f"rl/{result['summary']['what']}_error", result["summary"]["mean_error"], 0)
        _save_all(ckpt, model_path, model, venv, state, card)
    if meta.get("masks") and "masks" not in state:
        state["masks"] = _train_masks(out, seed, k, spec, relax, device, imitation, masks, writer, progress)
        _save_all(ckpt, model_path, model, venv, state, card)
    state["rollout_errors"] = []
    with tqdm(total=plan["sheets"], initial=state["sheets"], desc=f"{label} seed {seed} sheets",
              disable=not progress) as bar:
        tracker = _tracker(state, plan["sheets_per_episode"], bar)
        while state["rollouts"] < plan["rollouts"]:
            t0 = time.perf_counter()
            model.learn(total_timesteps=steps, callback=tracker, reset_num_timesteps=False,
                        tb_log_name=f"{config.algo}_seed{seed}")
            state["train_s"] += time.perf_counter() - t0
            state["rollouts"] += 1
            errors = np.array(state.pop("rollout_errors"))
            state["rollout_errors"] = []
            finite = errors[np.isfinite(errors)]
            row = {"trial": seed, "generation": state["rollouts"], "evaluations": state["sheets"],
                   "trial_evaluations": state["sheets"], "best_error": state["best_error"],
                   "mean_error": float(finite.mean()) if len(finite) else float("inf"),
                   "median_error": float(np.median(finite)) if len(finite) else float("inf"),
                   "diverged": int(len(errors) - len(finite))}
            state["history"].append(row)
            for tag in ("mean_error", "median_error", "best_error"):
                writer.add_scalar(f"rl/episode_{tag}" if tag != "best_error" else "rl/best_error", row[tag],
                                  state["sheets"])
            last = state["rollouts"] == plan["rollouts"]
            if _crossed(state["sheets"], plan["sheets_per_rollout"], config.eval_every) or last:
                result = card.evaluate(model)
                state["evals"].append({**result["summary"], "sheets": state["sheets"]})
                writer.add_scalar(f"rl/{result['summary']['what']}_error", result["summary"]["mean_error"],
                                  state["sheets"])
            if _crossed(state["sheets"], plan["sheets_per_rollout"], config.checkpoint_every) or last:
                _save_all(ckpt, model_path, model, venv, state, card)
    writer.close()
    state.pop("rollout_errors", None)
    design = {"trial": seed, "error": state["best_error"], **(state["best_design"] or {"top": [], "bottom": []}),
              "train_wall_s": state["train_s"]}
    return design, state["history"], state["sheets"]


def _demonstrations(out: Path, seed: int, k: int, spec: SheetSpec, relax: RelaxConfig, device: str, imitation,
                    progress: bool) -> tuple[np.ndarray, np.ndarray]:
    """The seed's demonstrations (``optim.imitation.demonstrations``), simulated once and kept in
    demos_seed{s}.npz."""
    from .imitation import kept_demonstrations

    return kept_demonstrations(out / f"demos_seed{seed}.npz", imitation.sheets, k, spec, relax, device, seed,
                               imitation.min_relief, progress)


def _imitate(out: Path, seed: int, model, venv, k: int, config: RLConfig, spec: SheetSpec, relax: RelaxConfig,
             device: str, imitation, writer, progress: bool) -> dict:
    """The policy's start by imitation (``optim.imitation``)."""
    from .imitation import imitate

    t0 = time.perf_counter()
    targets, genomes = _demonstrations(out, seed, k, spec, relax, device, imitation, progress)
    t1 = time.perf_counter()
    info = imitate(model, targets, genomes, imitation, action=config.action,
                   height_scale_m=venv.venv.envs[0].height_scale_m, seed=seed,
                   checkpoint=out / f"imitation_seed{seed}.pt", writer=writer, progress=progress)
    return {**info, "sheets": imitation.sheets, "demonstrations_s": t1 - t0, "wall_s": time.perf_counter() - t1}


def _train_masks(out: Path, seed: int, k: int, spec: SheetSpec, relax: RelaxConfig, device: str, imitation,
                 masks, writer, progress: bool) -> dict:
    """The mask net (``optim.masks``) on the imitation's demonstrations, kept in masks_seed{s}.pt."""
    from sim.devices import usable_cores

    from .masks import train_masks
    from .policy import torch_threads

    targets, genomes = _demonstrations(out, seed, k, spec, relax, device, imitation, progress)
    t0 = time.perf_counter()
    # Nothing is simulated while it trains, so it gets every core (1.6 times as fast on two as on one).
    with torch_threads(usable_cores()):
        designer = train_masks(targets, genomes, masks, seed=seed, device=device,
                               checkpoint=out / f"masks_seed{seed}.pt", writer=writer, progress=progress)
    return {"file": f"masks_seed{seed}.pt", **designer.info, "wall_s": time.perf_counter() - t0}


def _crossed(sheets: int, step: int, every: int) -> bool:
    """Whether the last rollout (``step`` sheets, ending at ``sheets``) passed a multiple of ``every`` (0: never)."""
    return bool(every) and sheets // every > (sheets - step) // every


def _save_all(ckpt: Path, model_path: Path, model, venv, state: dict, card):
    kept = {k: v for k, v in state.items() if k != "rollout_errors"}
    save_checkpoint(ckpt, model, venv, kept)
    tmp = model_path.with_name(model_path.stem + ".partial.zip")
    model.save(tmp)
    os.replace(tmp, model_path)
    card.write(kept)
