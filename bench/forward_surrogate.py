"""A forward surrogate trained once, on demonstrations: a small CNN from a design's fiber maps to its settled
heights, against the search's own surrogates (bench/NOTES.md, "A forward net trained on demonstrations").

The net sees each face's fiber mask, its bonds weighted by their runs' lengths (``surrogate.run_weights``) and
the disc, at the sheet's full resolution, and predicts the heights less their plane, in units of the training
set's mean |height|. An encoder pools twice, a dense layer joins the whole sheet (a fiber bends all of it),
and a decoder with skips comes back up.

    python bench/forward_surrogate.py --demos DIR/demos_seed0.npz --out OUT [--epochs 40] [--search]

Writes OUT/forward_surrogate.json: the net's and a ridge regression's R^2 and median relative error on the
last --held demonstrations (trained on the rest). With --search it then runs ``memetic_study.py`` on the
sheet's reachable targets (--reachable-seed, 480 sheets, population 16), once with the search's own screen
and once with the heights it screens by taken from the net (a child: its parent's simulated heights plus the
net's change between the two, as the search does with its own models).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from optim.surrogate import RUN_LENGTH, bond_features, run_weights  # noqa: E402
from sim.fibers import fiber_mask  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.metrics import plane_basis, remove_plane  # noqa: E402


def fiber_maps(genomes: np.ndarray, n: int) -> np.ndarray:
    """float32 (M, 7, n, n): masks (2), run-weighted bonds (face, direction: 4) and the disc of genomes
    (M, 2, k, 4)."""
    masks = np.zeros((len(genomes), 2, n, n), bool)
    for i, genome in enumerate(genomes):
        for face in range(2):
            for fiber in genome[face]:
                masks[i, face] |= fiber_mask(fiber, n)
    bonds = np.zeros((len(genomes), 2, 2, n, n), np.float32)
    bonds[:, :, 0, :-1, :] = run_weights(masks[:, :, :-1, :] & masks[:, :, 1:, :], 2, RUN_LENGTH)
    bonds[:, :, 1, :, :-1] = run_weights(masks[:, :, :, :-1] & masks[:, :, :, 1:], 3, RUN_LENGTH)
    disc = np.broadcast_to(disc_mask(n), (len(genomes), 1, n, n)).astype(np.float32)
    return np.concatenate([masks.astype(np.float32), bonds.reshape(len(genomes), 4, n, n), disc], axis=1)


def _down(x):
    """Average-pool by 2, the odd side padded."""
    return F.avg_pool2d(F.pad(x, (0, x.shape[-1] % 2, 0, x.shape[-2] % 2)), 2)


class ForwardNet(nn.Module):
    """(M, 7, n, n) fiber maps -> (M, n, n) heights less their plane, in the training set's units."""

    def __init__(self, n: int, width: int = 32):
        super().__init__()
        c = width
        self.n, self.mid = n, (n + 1) // 2
        low = (self.mid + 1) // 2

        def block(cin, cout):
            return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GELU(), nn.Conv2d(cout, cout, 3, padding=1),
                                 nn.GELU())

        self.e1, self.e2, self.e3 = block(7, c), block(c, 2 * c), block(2 * c, 4 * c)
        self.dense = nn.Sequential(nn.Linear(4 * c * low * low, 256), nn.GELU(), nn.Linear(256, 4 * c * low * low))
        self.d2, self.d1 = block(10 * c, 2 * c), nn.Sequential(block(3 * c, c), nn.Conv2d(c, 1, 1))

    def forward(self, x):
        a = self.e1(x)
        b = self.e2(_down(a))
        c = self.e3(_down(b))
        c = torch.cat([c, self.dense(c.flatten(1)).view_as(c)], 1)
        u = self.d2(torch.cat([F.interpolate(c, size=self.mid, mode="bilinear", align_corners=False), b], 1))
        return self.d1(torch.cat([F.interpolate(u, size=self.n, mode="bilinear", align_corners=False), a], 1))[:, 0]


def scores(predicted: np.ndarray, truth: np.ndarray) -> dict:
    """R^2 and the median relative L1 miss of plane-free disc heights (M, q)."""
    r2 = 1 - float(((predicted - truth) ** 2).sum() / (truth ** 2).sum())
    miss = np.abs(predicted - truth).sum(axis=1) / np.abs(truth).sum(axis=1)
    return {"r2": round(r2, 4), "median_relative_miss": round(float(np.median(miss)), 4)}


def train(genomes, heights, n: int, epochs: int, seed: int, device: str = "cpu") -> tuple[ForwardNet, float]:
    """The net fitted to (genomes, plane-free disc heights (M, q), metres); with the heights' unit."""
    torch.manual_seed(seed)
    disc = torch.tensor(disc_mask(n), device=device)
    unit = float(np.abs(heights).mean())
    y = np.zeros((len(heights), n, n), np.float32)
    y[:, disc_mask(n)] = heights / unit
    x, y = torch.tensor(fiber_maps(genomes, n), device=device), torch.tensor(y, device=device)
    net = ForwardNet(n).to(device)
    opt = torch.optim.AdamW(net.parameters(), 2e-3, weight_decay=1e-4)
    batch = 64
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-3, total_steps=epochs * (len(x) // batch))
    for _ in range(epochs):
        perm = torch.randperm(len(x)).to(device)
        for lo in range(0, len(x) - batch + 1, batch):
            idx = perm[lo:lo + batch]
            loss = (((net(x[idx]) - y[idx]) ** 2) * disc).sum() / (disc.sum() * batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    return net.eval(), unit


def predictor(net: ForwardNet, unit: float, n: int):
    """genomes (M, 2, k, 4) -> plane-free heights (M, q) at the disc's voxels, metres."""
    disc = disc_mask(n)
    device = next(net.parameters()).device

    def predict(genomes):
        x = torch.tensor(fiber_maps(np.asarray(genomes), n), device=device)
        with torch.no_grad():
            out = torch.cat([net(x[lo:lo + 512]) for lo in range(0, len(x), 512)]).cpu().numpy()
        return out[:, disc].astype(np.float64) * unit

    return predict


def ridge(x_train, y_train, x_test, strength: float = 1.0) -> np.ndarray:
    """Primal ridge regression from features to heights, the ridge relative to the features' mean variance."""
    xm, ym = x_train.mean(axis=0), y_train.mean(axis=0)
    xc = x_train - xm
    gram = xc.T @ xc
    gram += strength * np.mean(np.diag(gram)) * np.eye(len(gram))
    return ym + (x_test - xm) @ np.linalg.solve(gram, xc.T @ (y_train - ym))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, required=True, help="demos_seed{s}.npz from train --imitation")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--held", type=int, default=500, help="demonstrations kept out of the fit (the last ones)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search", action="store_true")
    ap.add_argument("--reachable-seed", type=int, default=5)
    ap.add_argument("--device", default="cpu", help="the net's and the searches' simulator's (cpu, cuda)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    if not args.demos.is_file():
        raise SystemExit(f"error: no demonstrations at {args.demos} (train --imitation writes demos_seed{{s}}.npz)")
    data = np.load(args.demos)
    genomes, tops = data["genomes"], data["targets"]
    n = tops.shape[-1]
    if len(genomes) <= args.held:
        raise SystemExit(f"error: {args.demos} holds {len(genomes)} demonstrations; --held {args.held} leaves none")
    disc = disc_mask(n)
    heights = remove_plane(np.nan_to_num(tops[:, disc]).astype(np.float64), plane_basis(n, disc))
    fit, test = slice(0, -args.held), slice(-args.held, None)
    t0 = time.perf_counter()
    net, unit = train(genomes[fit], heights[fit], n, args.epochs, args.seed, args.device)
    predict = predictor(net, unit, n)
    features = bond_features(genomes, n).astype(np.float64)
    result = {"demos": str(args.demos), "n": n, "fitted": len(genomes) - args.held, "held": args.held,
              "epochs": args.epochs, "train_s": round(time.perf_counter() - t0, 1),
              "net": scores(remove_plane(predict(genomes[test]), plane_basis(n, disc)), heights[test]),
              "ridge": scores(remove_plane(ridge(features[fit], heights[fit], features[test]), plane_basis(n, disc)),
                              heights[test])}
    print(json.dumps(result))
    args.out.mkdir(parents=True, exist_ok=True)
    if args.search:
        result["search"] = search(args, predict, n)
    (args.out / "forward_surrogate.json").write_text(json.dumps(result, indent=1))


def search(args, predict, n: int) -> dict:
    """Each search's best error at 160, 320 and 480 sheets, with the search's own screen and with the net's."""
    import memetic_study

    from optim import memetic

    own = memetic.Memetic._predicted
    out = {}
    for name in ("own", "net"):
        # The searches run in this process (--workers 0), so the net's predictions reach them.
        memetic.Memetic._predicted = own if name == "own" else (
            lambda self, model, features, designs, n: predict(designs))
        folder = args.out / name
        sys.argv = ["memetic_study.py", "--out", str(folder), "--diameter", str(n), "--named", "",
                    "--reachable", "6", "--reachable-seed", str(args.reachable_seed), "--budget", "480",
                    "--checkpoints", "160,320,480", "--workers", "0", "--device", args.device, "--variants",
                    json.dumps({name: {"population": 16}})]
        memetic_study.main()
        rows = json.loads((folder / "memetic_study.json").read_text())["rows"]
        out[name] = {"per_target_480": [r["error_at"]["480"] for r in rows],
                     "mean": {b: float(np.mean([r["error_at"][b] for r in rows])) for b in ("160", "320", "480")}}
    memetic.Memetic._predicted = own
    return out


if __name__ == "__main__":
    main()
