"""A learned designer that predicts where the fibers lie, not how to place them one by one (a study).

The imitation policy (``optim.imitation``) must name ten exact endpoints from a shape, one network pass per
fiber; its loss stays high because many designs make nearly the same shape. This study asks an easier
question of a network: which voxels of each face carry a fiber. A fully convolutional net (dilated 3x3
convolutions, so every output sees the whole sheet, plus a global-mean branch) reads the target's heights
(offset and tilt removed), its three second derivatives, the disc and x, y, and gives two probability maps
(top, bottom) trained by per-voxel cross-entropy on simulated random designs, each seen in the grid's 8
symmetries. Lines are decoded from the maps greedily: per face, up to k fibers from every distinct fiber of
the grid, each time the one whose still uncovered voxels hold the most probability above a threshold ``tau``
(none if no line gains). A few thresholds and noisy decodes give the start of a short memetic search.

    python bench/mask_designer.py --out OUT --work WORK --diameter 15 --demos 4096,8192 --epochs 30 --eval held

Writes OUT/mask_designer.json: the training losses and, per target, the first decode's error (one shot,
one sheet) and the refinement's best error at each of its generations (the decodes among its sheets).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from memetic_study import reachable  # noqa: E402

from envs.held_out import held_out_set  # noqa: E402
from optim.evaluate import Evaluator  # noqa: E402
from optim.imitation import canonical, demonstrations, symmetries  # noqa: E402
from optim.memetic import Memetic, MemeticConfig, inert_fiber, second_derivatives  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.metrics import plane_basis, remove_plane  # noqa: E402

CHANNELS = 7  # heights, disc, x, y, h_xx, h_yy, h_xy


def inputs(tops: np.ndarray, scale: tuple[float, float] | None = None):
    """(features float32 (m, 7, n, n), scale): heights (offset and tilt removed) and their second
    derivatives (per voxel, from a Gaussian of 0.7 voxel), each divided by its spread over ``tops`` unless
    ``scale`` (heights, derivatives) is given; the disc and x, y in [-1, 1]."""
    m, n = len(tops), tops.shape[-1]
    disc = disc_mask(n)
    h = remove_plane(np.stack([t[disc] for t in tops]).astype(np.float64), plane_basis(n, disc))
    x = np.zeros((m, CHANNELS, n, n), np.float32)
    x[:, 0][:, disc] = h
    x[:, 1] = disc
    x[:, 2], x[:, 3] = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    for b in range(m):
        x[b, 4:] = np.where(disc, second_derivatives(x[b, 0], disc, 0.7), 0)
    if scale is None:
        scale = (float(x[:, 0][:, disc].std()), float(x[:, 4:6][:, :, disc].std()))
    x[:, 0] /= scale[0]
    x[:, 4:] /= scale[1]
    return x, scale


class MaskNet(th.nn.Module):
    def __init__(self, width: int = 64):
        super().__init__()
        layers, c = [], CHANNELS
        for dilation in (1, 2, 4, 8, 1, 2, 4, 1):
            layers += [th.nn.Conv2d(c, width, 3, padding=dilation, dilation=dilation), th.nn.GELU()]
            c = width
        self.body = th.nn.Sequential(*layers)
        self.glob = th.nn.Linear(width, width)
        self.head = th.nn.Conv2d(2 * width, 2, 1)

    def forward(self, x):
        f = self.body(x)
        g = self.glob(f.mean((2, 3)))[:, :, None, None].expand_as(f)
        return self.head(th.cat([f, g], 1))


def train(tops, genomes, epochs: int, seed: int):
    """The net, the input scale and the losses per epoch; 5 % of the designs held back for validation."""
    th.manual_seed(seed)
    m, n = len(tops), tops.shape[-1]
    _, masks = canonical(genomes, n)
    labels = masks.any(axis=2).astype(np.float32)  # (m, 2, n * n): the voxels under a fiber, per face
    src, _ = symmetries(n)
    flat = tops.reshape(m, -1)
    x0, scale = inputs(tops)  # symmetry 0 is the identity
    # Each symmetry's image of a shape, with its own derivatives (a turn swaps h_xx and h_yy).
    x8 = th.tensor(np.stack([x0] + [inputs(flat[:, src[s]].reshape(tops.shape), scale)[0] for s in range(1, 8)]))
    y8 = th.tensor(np.stack([labels[:, :, src[s]] for s in range(8)]).reshape(8, m, 2, n, n))
    disc = th.tensor(disc_mask(n), dtype=th.float32)
    rng = np.random.default_rng(seed)
    order = rng.permutation(m)
    val, fit = th.tensor(order[:m // 20]), order[m // 20:]
    net = MaskNet()
    opt = th.optim.Adam(net.parameters(), 1e-3)

    def loss_of(x, y):
        bce = th.nn.functional.binary_cross_entropy_with_logits(net(x), y, reduction="none")
        return (bce * disc).sum() / (disc.sum() * 2 * len(x))

    history = []
    for epoch in range(epochs):
        net.train()
        perm, total = rng.permutation(fit), 0.0
        for lo in range(0, len(perm), 128):
            b = th.tensor(perm[lo:lo + 128])
            s = th.tensor(rng.integers(0, 8, size=len(b)))
            loss = loss_of(x8[s, b], y8[s, b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        net.eval()
        with th.no_grad():
            held = float(loss_of(x8[0, val], y8[0, val]))
        history.append({"epoch": epoch + 1, "train_loss": total / len(fit), "validation_loss": held})
        print(f"epoch {epoch + 1}: train {total / len(fit):.4f}, validation {held:.4f}", flush=True)
    return net, scale, history


def catalog(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(fibers (F, 4), masks float32 (F, n * n)): one fiber for each distinct set of disc voxels."""
    ends = [(a, b, c, d) for a in range(n) for b in range(n) for c in range(n) for d in range(n) if (a, b) <= (c, d)]
    fibers = np.array(ends, np.int64)
    masks = np.stack([fiber_mask(f, n).ravel() for f in fibers])
    on = masks.any(axis=1)
    _, first = np.unique(np.packbits(masks[on], axis=1), axis=0, return_index=True)
    return fibers[on][first], masks[on][first].astype(np.float32)


def decode(prob, k: int, lines, tau: float, inert, rng=None, noise: float = 0.0) -> np.ndarray:
    """A genome (2, k, 4) from per-face probabilities (2, n * n): greedily, the line whose uncovered voxels
    hold the most probability above ``tau`` (with Gaussian ``noise`` on the map, for a varied decode)."""
    fibers, masks = lines
    genome = np.zeros((2, k, 4), np.int64)
    for face in range(2):
        q = prob[face] + (noise * rng.standard_normal(prob[face].shape) if noise else 0.0)
        covered = np.zeros(len(q), bool)
        for f in range(k):
            gain = masks @ np.where(covered, 0.0, q - tau)
            best = int(np.argmax(gain))
            if gain[best] <= 0:
                genome[face, f:] = inert
                break
            genome[face, f] = fibers[best]
            covered |= masks[best] > 0
    return genome


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--diameter", type=int, default=15)
    ap.add_argument("--demos", default="4096", help="random designs to simulate, per seed: e.g. 4096,8192")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--eval", choices=("held", "reachable"), default="held",
                    help="the fixed held-out set (refined with 100 sheets, population 20, as `design --refine "
                         "100`) or 6 reachable targets of seed 5 (160 and 480 sheets, population 16)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--search-seed", type=int, default=0, help="the refinement's seed (the net's is 0)")
    ap.add_argument("--work", type=Path, help="a folder that keeps the simulated demonstrations for the next run")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    th.set_num_threads(2)
    k, spec, relax = 5, SheetSpec(diameter_voxels=args.diameter), RelaxConfig()
    n = spec.diameter_voxels
    t0 = time.perf_counter()
    parts = []
    for seed, count in enumerate(int(c) for c in args.demos.split(",")):
        cached = args.work / f"demos_d{n}_seed{seed}_{count}.npz" if args.work else None
        if cached is not None and cached.exists():
            with np.load(cached) as saved:
                parts.append((saved["targets"], saved["genomes"]))
            continue
        parts.append(demonstrations(count, k, spec, relax, args.device, seed))
        if cached is not None:
            args.work.mkdir(parents=True, exist_ok=True)
            np.savez(cached, targets=parts[-1][0], genomes=parts[-1][1])
    tops, genomes = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    demos_s = time.perf_counter() - t0
    net, scale, history = train(tops, genomes, args.epochs, seed=0)
    train_s = time.perf_counter() - t0 - demos_s
    if args.eval == "held":
        held = held_out_set(spec, relax=relax, device=args.device)
        targets, names, budgets, population = [h.heights for h in held], [h.name for h in held], (100,), 20
    else:
        targets = reachable(6, 5, k, spec, args.device)
        names, budgets, population = [f"reachable{i}" for i in range(len(targets))], (160, 480), 16
    with th.no_grad():
        prob = th.sigmoid(net(th.tensor(inputs(np.stack(targets), scale)[0]))).numpy().reshape(len(targets), 2, -1)
    lines, inert = catalog(n), inert_fiber(n)
    rows = []
    for t, (name, target, p) in enumerate(zip(names, targets, prob)):
        rng = np.random.default_rng(t)
        starts = [decode(p, k, lines, tau, inert) for tau in (0.5, 0.4, 0.6, 0.3, 0.7)]
        starts += [decode(p, k, lines, 0.5, inert, rng, 0.1) for _ in range(population // 2 - len(starts))]
        starts = np.stack(starts)[:population // 2]
        one = Evaluator(target, spec, relax, args.device, align="plane")(starts[:1])
        row = {"target": name, "one_shot": float(one.errors[0])}
        for budget in budgets:
            config = MemeticConfig(fibers_per_face=k, population=population, generations=-(-budget // population),
                                   trials=1, seed=args.search_seed)
            search, evaluator = Memetic(config, initial=starts), Evaluator(target, spec, relax, args.device,
                                                                           align="plane")
            state, curve = search.start(evaluator), {}
            curve[state.evaluations] = float(state.best_errors[0])
            while state.evaluations < budget:
                state = search.step(state, evaluator)
                curve[state.evaluations] = float(state.best_errors[0])
            row[f"refine_{budget}"], row[f"curve_{budget}"] = float(state.best_errors[0]), curve
        rows.append(row)
        print(name, {key: f"{v:.2%}" for key, v in row.items() if isinstance(v, float)}, flush=True)
    summary = {"one_shot": float(np.mean([r["one_shot"] for r in rows])),
               **{f"refine_{b}": float(np.mean([r[f"refine_{b}"] for r in rows])) for b in budgets}}
    (args.out / "mask_designer.json").write_text(json.dumps(
        {"diameter": n, "demos": args.demos, "search_seed": args.search_seed, "kept": len(tops), "epochs": args.epochs,
         "eval": args.eval,
         "demos_s": demos_s, "train_s": train_s, "history": history, "rows": rows, "mean": summary}, indent=1))
    print("mean", {key: f"{v:.2%}" for key, v in summary.items()})


if __name__ == "__main__":
    main()
