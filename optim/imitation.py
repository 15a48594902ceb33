"""Imitation from hindsight demonstrations: a policy's start before reinforcement learning.

Every simulated design is a solved example: its own settled shape is a target it meets exactly. So random
designs, simulated once in large batches, give (target, fibers) pairs for free, and the policy can learn by
supervised imitation what PPO would need many episodes of trial to find. Each demonstration is also seen
in the 8 symmetries of the square grid (turns by 90 degrees and mirrors), which map a design and its shape
onto another design and its shape (the physics is the same along x and y).

A face's fibers may be placed in any order, so the loss of a step is the policy's miss of the nearest fiber
still to place on that face (either endpoint first), and that fiber is the one placed. A fiber on no disc
voxel is taught as the grid's corner point, one inert fiber for all. Box actions learn the Gaussian's mean
by squared error (in the action's [-1, 1] units), discrete ones the four indices by log-likelihood.

Checkpoints after every epoch (``imitation_seed{s}.pt``: the policy, the optimizer, the random stream) make
a killed run resume exactly; the demonstrations are kept in ``demos_seed{s}.npz`` so they are simulated once.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.fibers import fiber_mask

DEMO_BATCH = {"cpu": 128, "cuda": 4096}  # designs simulated per call (each call updates the progress bar)


@dataclass(frozen=True, kw_only=True)
class ImitationConfig:
    """sheets: random designs simulated as demonstrations (those that settle with enough relief are kept);
    epochs: passes over them; batch: demonstrations per gradient step; validation: the share held back to
    measure the loss on; log_std: the Box policy's log standard deviation afterwards, so that reinforcement
    learning explores near the imitated design; min_relief: as ``envs.TargetDistribution``'s; augment: each
    demonstration seen in a random one of the grid's 8 symmetries at every epoch (else as simulated);
    time_limit_s: no epoch is started that would end past this many seconds of this call's training, at the
    rate of the epoch before (None: all epochs; a limit makes how far it gets depend on the machine)."""

    sheets: int
    epochs: int = 20
    batch: int = 256
    learning_rate: float = 1e-3
    validation: float = 0.05
    log_std: float = -2.0
    min_relief: float = 0.2
    augment: bool = True
    time_limit_s: float | None = None

    def __post_init__(self):
        if not isinstance(self.sheets, int) or self.sheets < 1:
            raise ValueError(f"imitation sheets must be a positive integer, got {self.sheets!r}")
        for name in ("epochs", "batch"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"imitation {name} must be a positive integer, got {getattr(self, name)!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"imitation learning_rate must be positive, got {self.learning_rate!r}")
        if not 0 <= self.validation < 1 or not 0 <= self.min_relief < 1:
            raise ValueError("imitation validation and min_relief must be fractions in [0, 1)")
        check_time_limit(self.time_limit_s, "imitation")

    def to_dict(self) -> dict:
        return asdict(self)


def check_time_limit(limit, what: str):
    if limit is not None and not (isinstance(limit, (int, float)) and limit > 0):
        raise ValueError(f"{what} time_limit_s must be a positive number of seconds or None, got {limit!r}")


def out_of_time(started: float, epoch_s: float, limit: float | None) -> bool:
    """Whether another epoch as long as the last would end past ``limit`` seconds after ``started``."""
    return limit is not None and time.perf_counter() - started + epoch_s > limit


def lattice_designs(rng: np.random.Generator, count: int, k: int, n: int) -> list:
    """``count`` designs of evenly spaced parallel chords (``optim.moves.lattice_design``) along the principal
    directions of a random quadric: its direction uniform, its two curvatures uniform in 0..1 with opposite
    signs, one of them zero a quarter of the time (a cylinder's single face). These are the layouts that bend
    the whole sheet one way per face, which random fibers seldom make."""
    from .evaluate import genome_to_pattern
    from .moves import Quadric, lattice_design

    designs = []
    for _ in range(count):
        theta, (a, b) = rng.uniform(0, np.pi), rng.uniform(0, 1, size=2)
        if rng.random() < 0.25:
            a, b = (0.0, b) if rng.random() < 0.5 else (a, 0.0)
        top, bottom = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
        quadric = Quadric(np.array([-a, b]), np.stack([bottom, top], axis=1), 1.0)
        designs.append(genome_to_pattern(lattice_design(rng, quadric, k, n)))
    return designs


def demonstrations(count: int, k: int, spec: SheetSpec, relax: RelaxConfig, device: str, seed: int,
                   min_relief: float = 0.2, progress: bool = True,
                   lattices: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(targets float32 (m, n, n) metres, NaN off the disc; genomes int64 (m, 2, k, 4)): ``count`` designs and
    their settled shapes, those that settled with enough relief only. A ``lattices`` share of them are
    ``lattice_designs``, the rest random designs (``envs.targets.random_designs``, the training
    distribution's); 0 keeps the designs of earlier versions, draw for draw."""
    from tqdm import tqdm

    from envs.targets import random_designs, settled_shapes

    if not 0 <= lattices <= 1:
        raise ValueError(f"lattices must be a share of the demonstrations in [0, 1], got {lattices!r}")
    n = spec.diameter_voxels
    chords = int(round(lattices * count))
    designs = random_designs(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(11,))), count - chords,
                             k, n)
    designs += lattice_designs(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(23,))), chords, k, n)
    step = DEMO_BATCH["cpu" if device == "cpu" else "cuda"]
    tops, genomes = [], []
    with tqdm(total=count, desc="demonstrations (sheets)", disable=not progress) as bar:
        for lo in range(0, count, step):
            part = designs[lo:lo + step]
            top, kept = settled_shapes(part, spec, relax, device, min_relief)
            tops.append(top.astype(np.float32))
            genomes += [[list(part[i].top), list(part[i].bottom)] for i in kept]
            bar.update(len(part))
    return np.concatenate(tops), np.array(genomes, np.int64).reshape(-1, 2, k, 4)


def kept_demonstrations(path: Path, sheets: int, k: int, spec: SheetSpec, relax: RelaxConfig, device: str, seed: int,
                        min_relief: float = 0.2, progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``demonstrations``, simulated once and kept at ``path`` (an .npz of targets and genomes): a run that
    finds the file reads it instead."""
    path = Path(path)
    if path.exists():
        with np.load(path) as saved:
            targets, genomes = saved["targets"], saved["genomes"]
    else:
        targets, genomes = demonstrations(sheets, k, spec, relax, device, seed, min_relief, progress)
        tmp = path.with_name(path.stem + ".partial.npz")
        # Uncompressed: design loads the library for every target, and inflating it took longer than the lookup.
        np.savez(tmp, targets=targets, genomes=genomes)
        os.replace(tmp, path)
    if not len(targets):
        raise ValueError(f"none of the {sheets} demonstration designs settled with enough relief; "
                         "simulate more of them or lower min_relief")
    return targets, genomes


def symmetries(n: int) -> tuple[np.ndarray, list]:
    """(src (8, n * n), maps): for each symmetry of the grid, the flat index each cell's value comes from
    (image = field[src]), and the map (i, j) -> (i', j') it applies to endpoints."""
    m = n - 1
    maps = [lambda i, j: (i, j), lambda i, j: (m - j, i), lambda i, j: (m - i, m - j), lambda i, j: (j, m - i),
            lambda i, j: (m - i, j), lambda i, j: (i, m - j), lambda i, j: (j, i), lambda i, j: (m - j, m - i)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    src = np.empty((8, n * n), np.int64)
    for s, f in enumerate(maps):
        ti, tj = f(i, j)
        src[s, (ti * n + tj).ravel()] = np.arange(n * n)
    return src, maps


def map_genomes(genomes: np.ndarray, f) -> np.ndarray:
    """Genomes (..., 4) with both endpoints of every fiber moved by the map f(i, j) -> (i', j') of ``symmetries``."""
    out = np.empty_like(genomes)
    out[..., 0], out[..., 1] = f(genomes[..., 0], genomes[..., 1])
    out[..., 2], out[..., 3] = f(genomes[..., 2], genomes[..., 3])
    return out


def canonical(genomes: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(genomes with every inert fiber replaced by the corner point, fiber masks bool (m, 2, k, n * n))."""
    genomes = genomes.copy()
    masks = np.zeros(genomes.shape[:3] + (n * n,), bool)
    for idx in np.ndindex(*genomes.shape[:3]):
        masks[idx] = fiber_mask(genomes[idx], n).ravel()
        if not masks[idx].any():
            genomes[idx] = 0
    return genomes, masks


def _step_losses(dist, action: str, cand, n: int):
    """(B, C) losses of the policy's distribution against candidate fibers (B, C, 4) as grid indices."""
    import torch as th

    if action == "box":
        mean = dist.distribution.mean
        target = cand.float() / (n - 1) * 2 - 1
        return ((mean[:, None, :] - target) ** 2).sum(-1)
    logp = th.stack([th.log_softmax(d.logits, -1) for d in dist.distribution], 1)  # (B, 4, n)
    return -th.gather(logp[:, None].expand(-1, cand.shape[1], -1, -1), 3, cand[..., None]).squeeze(-1).sum(-1)


def episode_loss(policy, action: str, targets, fibers, masks, k: int, n: int):
    """Mean loss over the 2k steps of a batch of demonstrations, placing the nearest remaining fiber each step.

    targets float (B, n * n) as the observation shows them; fibers long (B, 2, k, 4); masks bool (B, 2, k, n * n)."""
    import torch as th

    batch = len(targets)
    left = th.ones(batch, 2, k, dtype=th.bool, device=targets.device)
    grids = [th.zeros(batch, n * n, device=targets.device) for _ in range(2)]
    rows = th.arange(batch, device=targets.device)
    total = 0.0
    for step in range(2 * k):
        face = 0 if step < k else 1
        obs = {"target": targets, "top": grids[0], "bottom": grids[1],
               "remaining": th.full((batch,), 2 * k - step, dtype=th.long, device=targets.device)}
        dist = policy.get_distribution(obs)
        both = th.cat([fibers[:, face], fibers[:, face][..., [2, 3, 0, 1]]], 1)  # either endpoint first
        losses = _step_losses(dist, action, both, n)
        losses = losses.masked_fill(~left[:, face].repeat(1, 2), float("inf"))
        best, which = losses.min(1)
        total = total + best.mean()
        which = which % k
        left[rows, face, which] = False
        grids[face] = th.maximum(grids[face], masks[rows, face, which].float())
    return total / (2 * k)


def imitate(model, targets: np.ndarray, genomes: np.ndarray, config: ImitationConfig, *, action: str,
            height_scale_m: float, seed: int, checkpoint: Path | None = None, writer=None, progress: bool = True
            ) -> dict:
    """Train ``model``'s policy (stable-baselines3) to place the demonstrations' fibers for their targets.

    targets (m, n, n) metres, genomes (m, 2, k, 4). Returns the losses per epoch (train and validation)."""
    import torch as th
    from tqdm import tqdm

    n, k = targets.shape[-1], genomes.shape[2]
    policy, dev = model.policy, model.device
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(13,)))
    genomes, masks = canonical(genomes, n)
    scaled = np.clip(np.nan_to_num(targets / height_scale_m), -10, 10).reshape(len(targets), -1).astype(np.float32)
    val = rng.permutation(len(scaled))[:int(round(config.validation * len(scaled)))]
    train = np.setdiff1d(np.arange(len(scaled)), val)
    src, maps = symmetries(n)
    # Every symmetric image of every fiber's endpoints, computed once: (8, m, 2, k, 4).
    moved = np.stack([map_genomes(genomes, f) for f in maps])
    moved[:, ~masks.any(-1)] = 0  # an inert fiber stays the one corner point in every image
    put = lambda a, dtype=None: th.as_tensor(a, device=dev, dtype=dtype)  # noqa: E731
    t_scaled, t_masks, t_moved, t_src = put(scaled), put(masks), put(moved), put(src)
    optimizer = th.optim.Adam(policy.parameters(), lr=config.learning_rate)
    history, start = [], 0
    if checkpoint is not None and checkpoint.exists():
        saved = th.load(checkpoint, map_location=dev, weights_only=False)
        policy.load_state_dict(saved["policy"])
        optimizer.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        history, start = saved["history"], saved["epoch"]

    def loss_of(idx, sym):
        i, s = put(idx), put(sym)
        cells = t_src[s]  # (B, n * n)
        tgt = th.gather(t_scaled[i], 1, cells)
        msk = th.gather(t_masks[i], 3, cells[:, None, None, :].expand(-1, 2, k, -1))
        return episode_loss(policy, action, tgt, t_moved[s, i], msk, k, n)

    clock = time.perf_counter()
    with tqdm(total=config.epochs, initial=start, desc="imitation (epochs)", disable=not progress) as bar:
        for epoch in range(start, config.epochs):
            began = time.perf_counter()
            order = rng.permutation(train)
            sym = rng.integers(0, 8 if config.augment else 1, size=len(order))
            policy.set_training_mode(True)
            losses = []
            for lo in range(0, len(order), config.batch):
                loss = loss_of(order[lo:lo + config.batch], sym[lo:lo + config.batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
            policy.set_training_mode(False)
            with th.no_grad():
                held = float(loss_of(val, np.zeros(len(val), np.int64))) if len(val) else float("nan")
            row = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "validation_loss": held}
            history.append(row)
            if writer is not None:
                writer.add_scalar("imitation/train_loss", row["train_loss"], epoch + 1)
                writer.add_scalar("imitation/validation_loss", held, epoch + 1)
            if checkpoint is not None:
                tmp = checkpoint.with_name(checkpoint.name + ".partial")
                th.save({"policy": policy.state_dict(), "optimizer": optimizer.state_dict(),
                         "rng": rng.bit_generator.state, "history": history, "epoch": epoch + 1}, tmp)
                os.replace(tmp, checkpoint)
            bar.update(1)
            bar.set_postfix(loss=f"{row['train_loss']:.3f}", val=f"{held:.3f}", refresh=False)
            if epoch + 1 < config.epochs and out_of_time(clock, time.perf_counter() - began, config.time_limit_s):
                break
    if action == "box":
        with th.no_grad():
            policy.log_std.fill_(config.log_std)
    return {"epochs": history, "demonstrations": len(targets), "train": len(train), "validation": len(val),
            "time_limited": len(history) < config.epochs}
