"""A learned designer that predicts where the fibers lie: per-voxel fiber maps of both faces from a target.

A policy must name every endpoint exactly, and many designs make nearly the same shape, so it learns an
average of them. This net answers an easier question: which voxels of each face carry a fiber. It is fully
convolutional (dilated 3x3 convolutions, so every output sees the whole sheet, and a global-mean branch),
reads the target's heights (offset and tilt removed), their three second derivatives (a top fiber curls the
sheet up along itself, a bottom one down), the disc and x, y, and gives two probability maps (top, bottom).
It is trained by per-voxel cross-entropy on the same simulated random designs as ``optim.imitation``, each
seen in a random one of the grid's 8 symmetries. Fibers are decoded from the maps greedily: per face, the
line of a catalog whose still uncovered voxels hold the most probability above a threshold, up to k; a few
thresholds and noisy decodes give the varied designs that start a refinement (``optim.amortized.refine``).
The map decoded is the mean of the net's maps of the target's 8 symmetric images, each mapped back, and
each image's own map gives more decodes, at a few thresholds.

The net is kept, with its optimizer and random stream after every epoch, in ``masks_seed{s}.pt`` beside the
policy: the file is both the checkpoint a killed training resumes from and the designer ``design`` loads.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from sim.fibers import bresenham
from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane

from .imitation import canonical, check_time_limit, out_of_time, symmetries

# Input channels: heights, their second derivatives (h_xx, h_yy, h_xy), then the disc and x, y.
FIELDS = 4
CHANNELS = 7
SIGMA = 0.7  # voxels: the Gaussian the second derivatives are taken through
THRESHOLDS = (0.5, 0.4, 0.6, 0.3, 0.7)  # the decodes tried first, in this order
NOISE = 0.1  # the spread added to the maps for the further, varied decodes
CATALOG_SIDE = 21  # grids up to this side get every fiber in the decode's catalog
FIT_REACH = 3  # voxels: how far a fit step moves an endpoint
FIT_SPACING = 2  # voxels: decodes are fitted unless told where the catalog's lattice is this far apart


STEPS = 10_000  # gradient steps of a training whose epochs are not given (NOTES, "Twice the training steps")
MIN_EPOCHS, MAX_EPOCHS = 30, 300  # the most, so that a few hundred demonstrations do not train for an hour


@dataclass(frozen=True, kw_only=True)
class MaskConfig:
    """epochs: passes over the demonstrations (0: no mask net; None: ``epochs_for`` the demonstrations, enough
    for STEPS gradient steps, MIN_EPOCHS to MAX_EPOCHS); batch: demonstrations per gradient step
    (small: the net sits at the voxels' base rate for its first few hundred steps, so a few thousand
    demonstrations need many steps an epoch); width: channels of every convolution; validation: the share
    held back to measure the loss on; time_limit_s: as ``ImitationConfig``'s (None: all epochs)."""

    epochs: int | None = None
    batch: int = 32
    learning_rate: float = 1e-3
    width: int = 64
    validation: float = 0.05
    time_limit_s: float | None = None

    def __post_init__(self):
        if self.epochs is not None and (not isinstance(self.epochs, int) or self.epochs < 0):
            raise ValueError(f"mask epochs must be a non-negative integer (0: no mask net) or None (by the "
                             f"demonstrations), got {self.epochs!r}")
        for name in ("batch", "width"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"mask {name} must be a positive integer, got {getattr(self, name)!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"mask learning_rate must be positive, got {self.learning_rate!r}")
        if not 0 <= self.validation < 1:
            raise ValueError(f"mask validation must be a fraction in [0, 1), got {self.validation!r}")
        check_time_limit(self.time_limit_s, "mask")

    def to_dict(self) -> dict:
        return asdict(self)

    def epochs_for(self, train: int) -> int:
        """The epochs a training on ``train`` demonstrations runs: ``epochs``, or (None) enough for STEPS
        gradient steps of ``batch``, within MIN_EPOCHS and MAX_EPOCHS."""
        if self.epochs is not None:
            return self.epochs
        return min(MAX_EPOCHS, max(MIN_EPOCHS, math.ceil(STEPS / max(math.ceil(train / self.batch), 1))))


def mask_path(policy_path) -> Path:
    """masks_seed{s}.pt beside model_seed{s}.zip."""
    path = Path(policy_path)
    return path.with_name(path.stem.replace("model_seed", "masks_seed", 1) + ".pt")


def fields(tops: np.ndarray) -> np.ndarray:
    """float32 (m, 4, n, n): heights (metres, offset and tilt removed over the disc) and their second
    derivatives (per voxel squared, through a Gaussian of SIGMA voxels), zero off the disc. tops (m, n, n)
    metres, NaN off the disc. Each is equivariant: the fields of a shape's image under a grid symmetry are
    the image of its fields (``Features`` relies on it)."""
    from scipy.ndimage import gaussian_filter

    m, n = len(tops), tops.shape[-1]
    disc = disc_mask(n)
    h = remove_plane(np.stack([t[disc] for t in tops]).astype(np.float64), plane_basis(n, disc))
    out = np.zeros((m, FIELDS, n, n), np.float32)
    out[:, 0][:, disc] = h
    for b in range(m):
        filled = fill_out(out[b, 0].astype(np.float64), disc)
        for c, order in enumerate(((2, 0), (0, 2), (1, 1))):
            out[b, 1 + c] = np.where(disc, gaussian_filter(filled, SIGMA, order=order, mode="nearest"), 0)
    return out


def fill_out(field: np.ndarray, disc: np.ndarray) -> np.ndarray:
    """``field`` continued past the rim, ring by ring, each new voxel the mean of its known edge neighbours,
    so the derivatives see no false edge; unlike a nearest-voxel fill it breaks no ties, so it commutes
    with the grid's symmetries."""
    out, known = np.where(disc, field, 0.0), disc.copy()
    while not known.all():
        total, count = np.zeros_like(out), np.zeros_like(out)
        for axis in (0, 1):
            for step in (1, -1):
                v, k = np.roll(out, step, axis), np.roll(known, step, axis)
                edge = np.ones_like(known)  # np.roll wraps: drop what came round from the far side
                if step == 1:
                    edge[(slice(None),) * axis + (0,)] = False
                else:
                    edge[(slice(None),) * axis + (-1,)] = False
                total += np.where(k & edge, v, 0.0)
                count += k & edge
        new = ~known & (count > 0)
        out[new] = total[new] / count[new]
        known |= new
    return out


def hessian_maps(n: int) -> np.ndarray:
    """float32 (8, 3, 3): for each of ``optim.imitation.symmetries``, how (h_xx, h_yy, h_xy) of a field's
    image follow from the field's own at the same (moved) voxel: a turn swaps h_xx and h_yy, a mirror flips
    h_xy's sign (the Hessian of f(A^T p) is A H A^T for the map's linear part A)."""
    _, maps = symmetries(n)
    out = np.zeros((8, 3, 3), np.float32)
    for s, f in enumerate(maps):
        o = np.array(f(0, 0))
        a = np.stack([np.array(f(1, 0)) - o, np.array(f(0, 1)) - o], axis=1)  # columns: images of the axes
        for row, (p, q) in enumerate(((0, 0), (1, 1), (0, 1))):
            # (A H A^T)[p, q] = sum_cd A[p, c] A[q, d] H[c, d], with H[0,1] = H[1,0] = h_xy
            for col, (c, d) in enumerate(((0, 0), (1, 1), (0, 1))):
                w = a[p, c] * a[q, d] + (a[p, d] * a[q, c] if c != d else 0)
                out[s, row, col] = w
    return out


class Features:
    """The net's inputs for demonstrations in any of the 8 symmetries, built per batch from one copy of the
    fields (so memory holds m x 4 maps, not 8 x m x 7)."""

    def __init__(self, base, scale: tuple[float, float], n: int, device):
        import torch as th

        self.th, self.n = th, n
        self.base = th.as_tensor(base, device=device)
        self.scale = th.tensor([scale[0]] + [scale[1]] * 3, device=device).view(1, FIELDS, 1)
        src, _ = symmetries(n)
        self.src = th.as_tensor(src, device=device)
        self.hess = th.as_tensor(hessian_maps(n), device=device)
        disc = disc_mask(n).astype(np.float32)
        x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
        self.fixed = th.as_tensor(np.stack([disc, x, y]).astype(np.float32), device=device)

    def __call__(self, idx, sym):
        th, n = self.th, self.n
        cells = self.src[sym]  # (B, n * n)
        f = th.gather(self.base[idx].flatten(2), 2, cells[:, None, :].expand(-1, FIELDS, -1))
        f = th.cat([f[:, :1], th.einsum("brc,bcv->brv", self.hess[sym], f[:, 1:])], 1) / self.scale
        return th.cat([f.view(-1, FIELDS, n, n), self.fixed.expand(len(idx), -1, -1, -1)], 1)


def scales(base: np.ndarray, n: int) -> tuple[float, float]:
    """(heights, second derivatives): their spreads over the disc, the net's input units."""
    disc = disc_mask(n)
    return float(base[:, 0][:, disc].std()) or 1.0, float(base[:, 1:3][:, :, disc].std()) or 1.0


def make_net(width: int):
    import torch as th

    class MaskNet(th.nn.Module):
        def __init__(self):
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

    return MaskNet()


def torch_device(device: str) -> str:
    """Where a network trains for a simulator on ``device``: the GPU when the simulator uses one and torch sees it."""
    import torch as th

    return "cuda" if device.startswith("cuda") and th.cuda.is_available() else "cpu"


def train_masks(tops: np.ndarray, genomes: np.ndarray, config: MaskConfig, *, seed: int, device: str = "cpu",
                checkpoint: Path | None = None, writer=None, progress: bool = True) -> MaskDesigner:
    """Train the mask net on demonstrations: tops (m, n, n) metres, NaN off the disc, and the designs that
    settled into them, genomes (m, 2, k, 4). With ``checkpoint``, the state after every epoch is written
    there and a run that finds one resumes from it exactly."""
    import torch as th
    from tqdm import tqdm

    m, n, k = len(tops), tops.shape[-1], genomes.shape[2]
    if m < 2:
        raise ValueError(f"the mask net needs at least 2 demonstrations, got {m}")
    dev = torch_device(device)
    base = fields(tops)
    scale = scales(base, n)
    feats = Features(base, scale, n, dev)
    _, masks = canonical(genomes, n)
    labels = th.as_tensor(masks.any(axis=2).astype(np.float32), device=dev)  # (m, 2, n * n)
    disc = th.as_tensor(disc_mask(n).ravel().astype(np.float32), device=dev)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(17,)))
    order = rng.permutation(m)
    held = max(1, int(round(config.validation * m))) if config.validation else 0
    val, fit = order[:held], order[held:]
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        net = make_net(config.width).to(dev)
    opt = th.optim.Adam(net.parameters(), config.learning_rate)
    history, start = [], 0
    if checkpoint is not None and Path(checkpoint).exists():
        saved = th.load(checkpoint, map_location=dev, weights_only=False)
        # More epochs, or more time, train on from the checkpoint; anything else must be as it was.
        free = ("epochs", "time_limit_s")
        same = {key: v for key, v in saved["config"].items() if key not in free} == \
            {key: v for key, v in config.to_dict().items() if key not in free}
        if saved["n"] != n or saved["k"] != k or saved["demonstrations"] != m or not same:
            raise ValueError(f"{checkpoint}: a mask net for another sheet, fiber count, demonstrations or settings "
                             f"(it has {saved['n']} voxels, {saved['k']} fibers a face, {saved['demonstrations']} "
                             f"demonstrations, {saved['config']})")
        net.load_state_dict(saved["net"])
        opt.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        history, start = saved["history"], saved["epoch"]

    def loss_of(idx, sym):
        i, s = th.as_tensor(idx, device=dev), th.as_tensor(sym, device=dev)
        y = th.gather(labels[i], 2, feats.src[s][:, None, :].expand(-1, 2, -1))
        logits = net(feats(i, s)).flatten(2)
        bce = th.nn.functional.binary_cross_entropy_with_logits(logits, y, reduction="none")
        return (bce * disc).sum() / (disc.sum() * 2 * len(idx))

    clock, epochs = time.perf_counter(), config.epochs_for(len(fit))
    with tqdm(total=epochs, initial=start, desc="mask net (epochs)", disable=not progress) as bar:
        for epoch in range(start, epochs):
            began = time.perf_counter()
            net.train()
            perm, total = rng.permutation(fit), 0.0
            sym = rng.integers(0, 8, size=len(perm))
            for lo in range(0, len(perm), config.batch):
                batch = slice(lo, lo + config.batch)
                loss = loss_of(perm[batch], sym[batch])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(perm[batch])
            net.eval()
            with th.no_grad():
                v = float(loss_of(val, np.zeros(len(val), np.int64))) if len(val) else float("nan")
            row = {"epoch": epoch + 1, "train_loss": total / max(len(fit), 1), "validation_loss": v}
            history.append(row)
            if writer is not None:
                writer.add_scalar("masks/train_loss", row["train_loss"], epoch + 1)
                writer.add_scalar("masks/validation_loss", v, epoch + 1)
            if checkpoint is not None:
                _save(checkpoint, net, opt, rng, history, epoch + 1, scale, n, k, config, m)
            bar.update(1)
            bar.set_postfix(loss=f"{row['train_loss']:.3f}", val=f"{v:.3f}", refresh=False)
            if epoch + 1 < epochs and out_of_time(clock, time.perf_counter() - began, config.time_limit_s):
                break
    if checkpoint is not None and not Path(checkpoint).exists():  # 0 epochs: keep the untrained net all the same
        _save(checkpoint, net, opt, rng, history, 0, scale, n, k, config, m)
    return MaskDesigner(net.cpu().eval(), scale, n, k, {"epochs": history, "demonstrations": m,
                                                         "train": len(fit), "validation": len(val),
                                                         "config": config.to_dict(),
                                                         "time_limited": len(history) < epochs})


def _save(path, net, opt, rng, history, epoch, scale, n, k, config, m):
    import torch as th

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    th.save({"net": net.state_dict(), "optimizer": opt.state_dict(), "rng": rng.bit_generator.state,
             "history": history, "epoch": epoch, "scale": scale, "n": n, "k": k, "config": config.to_dict(),
             "demonstrations": m}, tmp)
    os.replace(tmp, path)


def load_masks(path) -> MaskDesigner:
    """The designer kept at ``path`` (a masks_seed{s}.pt), as trained so far."""
    import torch as th

    saved = th.load(path, map_location="cpu", weights_only=False)
    config = MaskConfig(**saved["config"])
    net = make_net(config.width)
    net.load_state_dict(saved["net"])
    return MaskDesigner(net.eval(), tuple(saved["scale"]), saved["n"], saved["k"],
                        {"epochs": saved["history"], "demonstrations": saved["demonstrations"],
                         "config": saved["config"]})


def ensemble(designers: list[MaskDesigner]) -> MaskDesigner:
    """One designer that reads the maps of all of ``designers`` (nets for one sheet and fiber count, such as
    ``fibersheet masks`` with other seeds), the first's info kept; raises ValueError on a mismatch."""
    first = designers[0]
    for other in designers[1:]:
        if (other.n, other.k) != (first.n, first.k):
            raise ValueError(f"mask nets for different sheets: {first.n} voxels and {first.k} fibers a face, "
                             f"against {other.n} and {other.k}")
    out = MaskDesigner(first.net, first.scale, first.n, first.k, {**first.info, "nets": len(designers)})
    out.members = [m for d in designers for m in d.members]
    return out


@lru_cache(maxsize=4)
def line_catalog(n: int):
    """(fibers int64 (F, 4), masks float32 scipy CSR (F, n * n)): one fiber for each distinct set of disc
    voxels among the decode's candidates. Grids up to CATALOG_SIDE get every fiber; larger ones every row
    and column segment and every fiber between the points of a lattice of about CATALOG_SIDE a side."""
    from scipy.sparse import csr_matrix

    disc = disc_mask(n)
    if n <= CATALOG_SIDE:
        points = [(a, b) for a in range(n) for b in range(n)]
    else:
        lattice = np.unique(np.round(np.linspace(0, n - 1, CATALOG_SIDE)).astype(int))
        points = [(int(a), int(b)) for a in lattice for b in lattice]
    ends = {(*p, *q) for p in points for q in points}  # both ways: a stepped line depends on where it starts
    if n > CATALOG_SIDE:
        ends |= {(a, line, b, line) for line in range(n) for a in range(n) for b in range(a, n)}
        ends |= {(line, a, line, b) for line in range(n) for a in range(n) for b in range(a, n)}
    seen, fibers, rows = set(), [], []
    for end in sorted(ends):
        cells = tuple(sorted({x * n + y for x, y in bresenham(*end) if disc[x, y]}))
        if cells and cells not in seen:
            seen.add(cells)
            fibers.append(end)
            rows.append(cells)
    indptr = np.cumsum([0] + [len(r) for r in rows])
    indices = np.fromiter((c for r in rows for c in r), np.int64, count=int(indptr[-1]))
    masks = csr_matrix((np.ones(len(indices), np.float32), indices, indptr), shape=(len(rows), n * n))
    return np.array(fibers, np.int64), masks


def decode(prob: np.ndarray, k: int, catalog, tau: float, inert, rng=None, noise: float = 0.0,
           fit: bool = False, swaps: int = 0) -> np.ndarray:
    """A genome (2, k, 4) from per-face probabilities (2, n * n): greedily, the catalog's line whose uncovered
    voxels hold the most probability above ``tau`` (with Gaussian ``noise`` on the map, for a varied decode).
    A face that gains from fewer than k lines gets inert fibers for the rest (or repeats its last line on
    grids without an inert fiber, which adds no voxel). With ``fit``, each face's lines are then moved
    off the catalog's lattice to wherever they cover more of the map (``fit_face``), and with ``swaps`` (a
    count of catalog lines) each fitted fiber is then replaced where that covers more (``swap_face``)."""
    fibers, masks = catalog
    genome = np.zeros((2, k, 4), np.int64)
    for face in range(2):
        q = prob[face] + (noise * rng.standard_normal(prob[face].shape) if noise else 0.0)
        covered = np.zeros(len(q), bool)
        for f in range(k):
            gain = masks @ np.where(covered, 0.0, q - tau)
            best = int(np.argmax(gain))
            if gain[best] <= 0 and (f > 0 or inert is not None):
                genome[face, f:] = inert if inert is not None else genome[face, f - 1]
                break
            genome[face, f] = fibers[best]
            covered[masks.indices[masks.indptr[best]:masks.indptr[best + 1]]] = True
        if fit:
            n = int(round(np.sqrt(len(q))))
            genome[face] = fit_face(genome[face], q - tau, n, inert)
            if swaps:
                genome[face] = swap_face(genome[face], q - tau, n, catalog, swaps)
    return genome


def fit_default(n: int) -> bool:
    """Whether an n-voxel grid's decodes are fitted unless told: where the catalog's lattice points are
    FIT_SPACING voxels apart or more (the paper's 50-voxel sheet: 2.45), so that the plain decode misses
    the endpoints of most fibers. On finer lattices it loses little, and a blurry map's fragments fitted
    into longer lines made worse shapes (bench/NOTES.md, "The decode off the catalog's lattice")."""
    return n > CATALOG_SIDE and (n - 1) / (CATALOG_SIDE - 1) >= FIT_SPACING


@lru_cache(maxsize=16)
def _flat_disc(n: int) -> np.ndarray:
    return disc_mask(n).ravel()


@lru_cache(maxsize=65536)
def _cells(fiber: tuple[int, int, int, int], n: int) -> np.ndarray:
    # fiber_mask's voxels, sorted, without an n x n image per line: the fit and the swaps climb through
    # tens of thousands of lines a decode, nearly all new
    disc = _flat_disc(n)
    cells = sorted(c for c in (x * n + y for x, y in bresenham(*fiber)) if disc[c])
    return np.array(cells, np.int64)


def line_moves(fiber: tuple[int, int, int, int], n: int, reach: int = FIT_REACH) -> set:
    """The fibers near ``fiber`` (x0, y0, x1, y1) on an n-voxel grid: drawn from its other end (a stepped
    line's voxels depend on where it starts), one endpoint moved up to ``reach`` voxels either way on
    each axis, the whole line slid as far, and either end taken up to ``reach`` voxels further along the
    line or back (so a line can grow past a lattice point without turning)."""
    x0, y0, x1, y1 = fiber
    out = {(x1, y1, x0, y0)}
    span = range(-reach, reach + 1)
    for dx in span:
        for dy in span:
            out |= {(x0 + dx, y0 + dy, x1, y1), (x0, y0, x1 + dx, y1 + dy), (x0 + dx, y0 + dy, x1 + dx, y1 + dy)}
    d = np.array([x1 - x0, y1 - y0], np.float64)
    u = d / max(np.abs(d).max(), 1)
    for s in span:
        for t in span:
            a, b = np.round(np.array([x0, y0]) - s * u), np.round(np.array([x1, y1]) + t * u)
            out.add((int(a[0]), int(a[1]), int(b[0]), int(b[1])))
    out.discard(fiber)
    return {f for f in out if min(f) >= 0 and max(f) < n}


def climb(fiber: tuple[int, int, int, int], weight: np.ndarray, n: int) -> tuple[tuple, float]:
    """The fiber moved (``line_moves``) step by step while the ``weight`` (n * n) of its voxels grows, and
    that weight."""
    best, gain = fiber, float(weight[_cells(fiber, n)].sum())
    while True:
        moves = sorted(line_moves(best, n))
        gains = np.array([weight[_cells(f, n)].sum() for f in moves])
        if not len(moves) or gains.max() <= gain + 1e-12:
            return best, gain
        best, gain = moves[int(np.argmax(gains))], float(gains.max())


def left_by_others(weight: np.ndarray, cells: list, i: int) -> np.ndarray:
    """``weight`` (n * n) with the voxels of every fiber but the i-th (``cells``: each fiber's voxels) at 0."""
    others = np.zeros(len(weight), bool)
    for j, c in enumerate(cells):
        if j != i:
            others[c] = True
    return np.where(others, 0.0, weight)


def highest(scores: np.ndarray, count: int) -> np.ndarray:
    """The indices of the ``count`` highest ``scores``, highest first, ties in index order: the head of a
    stable argsort of -scores, without sorting the whole catalog."""
    if count >= len(scores):
        return np.argsort(-scores, kind="stable")
    cut = np.partition(scores, len(scores) - count)[len(scores) - count]
    above, tied = np.flatnonzero(scores > cut), np.flatnonzero(scores == cut)
    chosen = np.concatenate([above, tied[:count - len(above)]])
    return chosen[np.argsort(-scores[chosen], kind="stable")]


def swap_face(face: np.ndarray, weight: np.ndarray, n: int, catalog, tries: int, rounds: int = 4) -> np.ndarray:
    """A face's fibers (k, 4), each in turn replaced by the best, once climbed (``climb``), of the ``tries``
    catalog lines that gain most on the voxels the others leave, where that covers more ``weight``; at most
    ``rounds`` passes. The greedy decode and the fit's climb leave fibers split or joined across the true
    ones even on a design's own exact map (bench/NOTES.md, "All 48 decodes, and a second search seed")."""
    fibers, masks = catalog
    face = face.copy()
    cells = [_cells(tuple(int(v) for v in f), n) for f in face]
    for _ in range(rounds):
        changed = False
        for i in range(len(face)):
            w = left_by_others(weight, cells, i)
            current = float(w[cells[i]].sum())
            for c in highest(masks @ w, tries):
                line, gain = climb(tuple(int(v) for v in fibers[c]), w, n)
                if gain > current + 1e-9:
                    face[i], cells[i], current, changed = line, _cells(line, n), gain, True
        if not changed:
            break
    return face


def fit_face(face: np.ndarray, weight: np.ndarray, n: int, inert, rounds: int = 4) -> np.ndarray:
    """A face's fibers (k, 4), each in turn moved (``line_moves``, step by step while it gains) to where the
    voxels it alone covers hold the most ``weight`` (n * n: the map less the threshold), the others held;
    at most ``rounds`` passes over the face. A fiber left with nothing to gain (the others now cover what
    it did) becomes ``inert`` (where the grid has one); inert fibers stay so."""
    face = face.copy()
    cells = [_cells(tuple(int(v) for v in f), n) for f in face]
    for _ in range(rounds):
        changed = False
        for i in range(len(face)):
            if not len(cells[i]):
                continue
            best, gain = climb(tuple(int(v) for v in face[i]), left_by_others(weight, cells, i), n)
            if gain <= 0 and inert is not None:
                best = tuple(int(v) for v in inert)
            if best != tuple(int(v) for v in face[i]):
                face[i], cells[i], changed = best, _cells(best, n), True
        if not changed:
            break
    return face


class MaskDesigner:
    """A trained mask net with the input scale it was trained with, for an n-voxel sheet and k fibers a face;
    or several such nets (``ensemble``), whose maps are read together."""

    def __init__(self, net, scale: tuple[float, float], n: int, k: int, info: dict):
        self.net, self.scale, self.n, self.k, self.info = net, scale, n, k, info
        self.members = [(net, scale)]

    def maps(self, targets) -> np.ndarray:
        """float (8 e, m, 2, n * n): each voxel's chance of a fiber, per face, for targets (m, n, n) metres, read
        by each of the e nets from each of the targets' 8 images under the grid's symmetries
        (``optim.imitation.symmetries``) and mapped back onto the target's own grid; image-major, so the
        first e are the nets' maps of the target as given ([0]: the first net's)."""
        import torch as th

        targets = np.asarray(targets, np.float64)
        if targets.ndim != 3 or targets.shape[1:] != (self.n, self.n):
            raise ValueError(f"the mask net is for {self.n}x{self.n} targets, got shape {targets.shape[1:]}")
        m, e = len(targets), len(self.members)
        idx, sym = th.arange(m).repeat(8), th.arange(8).repeat_interleave(m)
        base = fields(targets)  # the same for every net; each scales it as it was trained to
        back = np.empty((8, e, m, 2, self.n * self.n))
        for j, (net, scale) in enumerate(self.members):
            feats = Features(base, scale, self.n, "cpu")
            src = feats.src.numpy()
            with th.no_grad():
                out = th.sigmoid(net(feats(idx, sym))).flatten(2).numpy().astype(np.float64)
            out = out.reshape(8, m, 2, -1)
            for s in range(8):  # the image's voxel v shows the target's voxel src[s, v]
                back[s, j][..., src[s]] = out[s]
        return back.reshape(8 * e, m, 2, -1)

    def probabilities(self, targets, symmetric: bool = True) -> np.ndarray:
        """float (m, 2, n * n): each voxel's chance of a fiber, per face, for targets (m, n, n) metres: the mean
        of the 8 symmetric images' maps of every net (``maps``; a net saw every image in training, and its
        errors differ between them and from another net's), or with ``symmetric`` False the mean of the nets'
        maps of the target as given."""
        return self._mean(self.maps(targets), symmetric)

    def _mean(self, maps: np.ndarray, symmetric: bool) -> np.ndarray:
        """The mean of ``maps`` (as ``maps`` gives them): of all, or of the nets' own maps alone."""
        return maps.mean(0) if symmetric else maps[:len(self.members)].mean(0)

    def designs(self, target, count: int, seed: int, fit: bool | None = None, symmetric: bool = True,
                swaps: int = 0) -> np.ndarray:
        """int64 (count, 2, k, 4): the decodes of the map (``probabilities``) at THRESHOLDS first (the first is
        the designer's one-shot design); if ``symmetric``, then each net's 8 images' own maps decoded at
        each of the first three thresholds in turn, designs that differ as wholes (so the 12 designs after
        a first generation of 12, which lead a search's first restart, are nearly as good as its own); then
        noisy decodes (seeded) of the map for the rest. Each is fitted (``decode``) if asked, or by
        ``fit_default`` (None), and a fitted one swapped with ``swaps`` catalog lines (0: not)."""
        from .moves import inert_fiber

        fit = fit_default(self.n) if fit is None else fit
        if count < 1:
            return np.zeros((0, 2, self.k, 4), np.int64)
        maps = self.maps(np.asarray(target)[None])[:, 0]
        prob = self._mean(maps, symmetric)
        catalog, inert = line_catalog(self.n), inert_fiber(self.n)
        out = [decode(prob, self.k, catalog, tau, inert, fit=fit, swaps=swaps) for tau in THRESHOLDS[:count]]
        if symmetric:
            for tau in THRESHOLDS[:3]:
                out += [decode(image, self.k, catalog, tau, inert, fit=fit, swaps=swaps)
                        for image in maps[:count - len(out)]]
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(19,)))
        out += [decode(prob, self.k, catalog, THRESHOLDS[0], inert, rng, NOISE, fit, swaps)
                for _ in range(count - len(out))]
        return np.stack(out)
