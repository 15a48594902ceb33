"""The policy network for FiberSheet-v0: a small CNN over the observation's grids, and loading a trained policy.

The observation holds three n x n grids (the target, the top fibers, the bottom fibers), flattened, and the
count of fibers still to place. A flat MLP takes each of the 3 n^2 inputs (7,500 on the paper's sheet) on
its own, blind to which voxels are neighbours; ``GridCNN`` stacks the grids as channels of one image. Three
constant channels join them, x, y and the disc: a fiber is an action in absolute grid coordinates, and
convolutions alone cannot tell where on the sheet they are looking. The remaining-fibers count (one-hot, as
stable-baselines3 hands a Discrete space over) joins after the convolutions.

Needs the ``rl`` extra (stable-baselines3 and torch).
"""

from __future__ import annotations

import json
import math
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sim.grid import disc_mask

POLICY_NETS = ("cnn", "mlp")


def pool_matrix(side: int, size: int) -> np.ndarray:
    """(size, side): row i averages the cells floor(i side / size) .. ceil((i + 1) side / size) - 1, the
    windows of an adaptive average pool."""
    matrix = np.zeros((size, side), np.float32)
    for i in range(size):
        start, end = (i * side) // size, -((-(i + 1) * side) // size)
        matrix[i, start:end] = 1.0 / (end - start)
    return matrix


class AreaPool(nn.Module):
    """nn.AdaptiveAvgPool2d(size) on (batch, channels, side, side) as two fixed matrix products. torch's own
    pool has no deterministic backward on CUDA, so a seeded policy trained on a GPU came out different on
    every run; matrix products repeat."""

    def __init__(self, side: int, size: int):
        super().__init__()
        self.register_buffer("matrix", th.as_tensor(pool_matrix(side, size)), persistent=False)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.einsum("is,bcst,jt->bcij", self.matrix, x, self.matrix)


class GridCNN(BaseFeaturesExtractor):
    """Features (batch, features_dim) from FiberSheet-v0's Dict observation.

    Image (batch, 6, n, n): target, top, bottom, x, y, disc. Convolutions: 3x3 with ``channels[0]`` filters at
    full resolution, then 3x3 stride-2 ones (``channels[1:]``), ReLU after each; an average pool to at most
    6 x 6 keeps the linear layer the same size on any sheet; then a linear layer over the features and the
    remaining-fibers one-hot, ReLU."""

    def __init__(self, observation_space, channels: tuple[int, ...] = (32, 64, 64), features_dim: int = 256):
        super().__init__(observation_space, features_dim)
        cells = observation_space["target"].shape[0]
        self.n = n = math.isqrt(cells)
        if n * n != cells:
            raise ValueError(f"GridCNN needs square grids, got {cells} cells")
        c = (n - 1) / 2.0
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        fixed = np.stack([(i - c) / c, (j - c) / c, disc_mask(n)]).astype(np.float32)
        self.register_buffer("fixed", th.as_tensor(fixed)[None], persistent=False)
        layers, width = [], 6
        for k, out in enumerate(channels):
            layers += [nn.Conv2d(width, out, 3, stride=1 if k == 0 else 2, padding=1), nn.ReLU()]
            width = out
        self.cnn = nn.Sequential(*layers)
        with th.no_grad():
            side = self.cnn(th.zeros(1, 6, n, n)).shape[-1]
        self.pool = nn.Sequential(*([AreaPool(side, 6)] if side > 6 else []), nn.Flatten())
        remaining = observation_space["remaining"].n
        self.head = nn.Sequential(nn.Linear(width * min(side, 6) ** 2 + remaining, features_dim), nn.ReLU())

    def forward(self, obs) -> th.Tensor:
        batch = obs["target"].shape[0]
        grids = th.stack([obs[key].reshape(batch, self.n, self.n) for key in ("target", "top", "bottom")], 1)
        image = th.cat([grids, self.fixed.expand(batch, -1, -1, -1)], 1)
        features = self.pool(self.cnn(image))
        return self.head(th.cat([features, obs["remaining"].reshape(batch, -1)], 1))


def policy_kwargs(net: str, algo: str, action: str, log_std_init: float) -> dict:
    """stable-baselines3 policy_kwargs for ``net`` ("cnn": GridCNN; "mlp": SB3's own flat extractor)."""
    if net not in POLICY_NETS:
        raise ValueError(f"unknown policy network {net!r}; choose cnn or mlp")
    kwargs = {"net_arch": dict(pi=[256], vf=[256]) if algo == "ppo" else dict(pi=[256], qf=[256])}
    if net == "cnn":
        kwargs["features_extractor_class"] = GridCNN
    if action == "box":
        kwargs["log_std_init"] = log_std_init
    return kwargs


@contextmanager
def torch_threads(count: int):
    """torch on ``count`` CPU threads while inside."""
    before = th.get_num_threads()
    th.set_num_threads(count)
    try:
        yield
    finally:
        th.set_num_threads(before)


def one_torch_thread():
    """The network on one CPU thread while inside: the simulator's batch already runs a thread per core, and on a
    busy two-core machine a gradient step on torch's two threads took 50 times as long as on one."""
    return torch_threads(1)


class PolicyError(ValueError):
    """A policy file that is missing, unreadable or made for another sheet or action space."""


def card_path(model_path) -> Path:
    """Where ``train`` writes a policy's model card: model_seed0.zip -> model_seed0.card.json."""
    return Path(model_path).with_suffix(".card.json")


def policy_meta(path) -> dict:
    """The metadata of a model_seed*.zip written by ``train``: its model card, or the run's config.json for a
    policy trained before cards were written."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"{path}: no such policy file")
    card, config = card_path(path), path.parent / "config.json"
    if card.exists():
        meta = json.loads(card.read_text())
    elif config.exists():
        meta = json.loads(config.read_text())
    else:
        raise PolicyError(f"{path}: no model card ({card.name}) or config.json beside it; pass a model saved by "
                          "'fibersheet train'")
    meta.setdefault("action", "box")
    meta.setdefault("reward", "final")
    return meta


def load_policy(path):
    """(model, metadata) from a model_seed*.zip written by ``train`` (metadata: ``policy_meta``)."""
    from .rl import algo_class

    path = Path(path)
    meta = policy_meta(path)
    try:
        model = algo_class(meta.get("algo", "ppo")).load(path, device="cpu")
    except Exception as exc:  # SB3 raises many kinds on a bad zip
        raise PolicyError(f"{path}: not a stable-baselines3 policy ({type(exc).__name__}: {exc})") from None
    return model, meta
