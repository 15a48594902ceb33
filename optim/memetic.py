"""A memetic search built for the batched simulator: every generation is one large batch of new sheets.

Each trial keeps a small pool of the best distinct designs. A generation draws ``population`` children
from the pool; each child is its parent changed by one to three moves, the moves picked in proportion to
how often they have recently improved on a parent (adaptive operator selection). The moves use the
problem's structure: on this voxel sheet only a face-connected chain of fiber voxels carries tension, so
an axis-aligned fiber is one continuous strain limiter while a stepped one is several short pieces joined
through soft voxels. Hence, beside the paper's endpoint redraw, there are moves that snap a fiber onto a
row or a column, extend it to the rim, lay a fresh row or column fiber, nudge one endpoint or the whole
fiber by a voxel or two, drop a fiber off the disc, move it to the other face, and recombine two pool
designs fiber by fiber. Three more are steered by a curvature guide (``curvature_need``): a top fiber curls
the sheet up along itself and a bottom fiber down, so the principal curvatures the target still lacks say
where a fiber is missing, on which face and along which direction ('add', 'add_axis'), or which fiber
works against it ('remove'); the guide also decides which fiber the other moves change. A ``polish``
share of every generation tries the best design's untried one-voxel neighbours. Every simulated child that
differs from the best in one fiber is kept as the exact change it made to the heights; such changes to
fibers apart often add up to within about a tenth (fibers side by side interact more), so a ``combine``
share of each generation is the best design with the sets of two to four kept changes whose summed effect
is predicted closest to the target (a change that alone makes things worse often completes another, which
no single move finds). The pool holds one design per niche: a design that shares most of its fiber
voxels with a better one is left out, so the moves work on several basins at once while the polish and the
combinations work on the best. The pool, the polish and the moves' successes rank sheets by the geometric mean
of the height error and a curvature error (``evaluate.curvature_errors``, weight ``curvature``): a design
that has some of the true fibers right bends the sheet rightly where they lie, which the height error,
summing every fiber's miss over the whole disc, rewards less; the design reported is the one of least
height error. When a trial's best has not improved for ``patience`` generations the pool
restarts from fresh designs (the best so far is kept apart and reported); fresh designs come from three
priors (the paper's uniform draw, rows and columns, and the guide on the flat sheet).

From the second generation a linear surrogate of the settled heights screens the candidates (``screen``
drawn per sheet simulated), picks the swaps and lays ``designs`` whole designs a generation from no fibers,
fiber by fiber. By default it is a blend: a bending plate whose rest curvature the fibers' bonds set
(``plate.PlateModel``: the grid fixes the map, two scales are fitted, so it is useful from the first
sixteen sheets), and ridge regression on the trial's sheets (``surrogate.ShapeModel``), which learns what
the plate's linear physics leaves out once it has the sheets; each is weighted by the other's error.

Two genomes that put fibers on the same voxels are the same sheet, so designs are keyed by their fiber
masks: no sheet is simulated twice, and every generation simulates exactly ``population`` new sheets per
trial, which makes the budget exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.fibers import fiber_mask
from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane, simulation_error

from .evaluate import Evaluator, second_derivatives
from .ga import SearchConfig, kept_best, record_history, trial_rngs
from .plate import Blend, PlateModel
from .surrogate import ShapeModel, bond_features, disc_heights, fiber_features, full_tops

MOVES = ("nudge", "shift", "snap", "extend", "axis", "redraw", "uniform", "drop", "face", "cross", "add", "add_axis",
         "remove")
# Moves that pick their own fiber from the guide; the others change a fiber drawn by the guide's weights.
GUIDED = ("add", "add_axis", "remove")
# Recent successes fade by this factor a generation, so the move weights follow the search's stage.
DECAY = 0.8
FLOOR = 0.02  # no move's probability falls below this share
# Screening: the surrogate learns from each trial's latest MEMORY sheets; EXPLORE of each generation is drawn
# from the candidates it ranks low, so its blind spots still get simulated.
MEMORY = 384
EXPLORE = 0.25
# Swaps: each generation the surrogate scores every one-fiber replacement from a fresh catalog of SWAP_FIBERS
# fibers in the best pool designs, its error read at SWAP_OUTPUTS disc voxels at most; the best SWAP_GREEDY
# first swaps are carried on greedily, a fiber at a time, to SWAP_DEPTH swaps.
SWAP_FIBERS = 1024
SWAP_OUTPUTS = 1200
SWAP_GREEDY = 4
SWAP_DEPTH = 3
# Combining: the simulated one-fiber changes of the best design (its polish neighbours, its one-swap
# children...) are kept, COMBINE_MEMORY at most, as the exact change each made to the heights; on this sheet
# such changes add up to within about a tenth, so sets of up to COMBINE_DEPTH of them are ranked by their
# summed changes.
COMBINE_MEMORY = 256
COMBINE_DEPTH = 4
# Candidate kinds: drawn by the moves, swaps chosen by the surrogate, combinations of simulated changes.
MOVED, SWAPPED, COMBINED = 0, 1, 2
SURROGATES = ("plate", "learned", "blend")


@dataclass(frozen=True, kw_only=True)
class MemeticConfig(SearchConfig):
    """population: new sheets per generation per trial; generations: the initial one included; elites: the
    pool's size; patience: generations without a new best before the pool restarts; polish: the share of
    each generation spent on the best design's untried one-voxel neighbours; screen: candidates drawn per
    sheet simulated, of which a surrogate fitted to the trial's simulated sheets picks the ones to simulate
    (1: none, every drawn child is simulated); swap: the share of the candidates that are the best pool
    designs with one to three fibers replaced by those the surrogate predicts best, from a fresh catalog of
    fibers (only with screening, once the surrogate has data); combine: the share that is the best design
    with two to four of its simulated one-fiber changes together, picked by their summed effect; niche: the
    pool keeps no design that shares more than this share of its fiber voxels with a better one in the pool
    (0: the pool is the best designs however alike), so that several basins are worked on at once;
    curvature: the weight w of the curvature error in the score that ranks sheets for the pool, the moves'
    successes and the polish, error^(1 - w) * curvature_error^w (0: the height error alone); surrogate:
    the model that screens, swaps and designs: "plate" (``plate.PlateModel``, a bending plate with two
    scales fitted to the trial's sheets), "learned" (``surrogate.ShapeModel``, ridge regression on them, which
    needs two generations of data before it screens) or "blend" (``plate.Blend``, the two weighted by their
    errors); designs: how many designs per generation the surrogate lays from no fibers (``designed``), each
    from a random half of the swaps' catalog, offered with the swaps (and, once the surrogate has data, at
    restarts). The design reported is always the one with the least error."""

    population: int = 48
    generations: int = 50
    elites: int | None = None  # default: 6, or the population if it is smaller
    patience: int = 12
    polish: float = 0.25
    screen: int = 4
    swap: float = 0.5
    combine: float = 0.125
    niche: float = 0.5
    curvature: float = 0.5
    surrogate: str = "blend"
    designs: int = 4

    def __post_init__(self):
        super().__post_init__()
        if self.elites is None:
            object.__setattr__(self, "elites", min(6, self.population))
        if not isinstance(self.elites, int) or not 1 <= self.elites <= self.population:
            raise ValueError(f"elites must be an integer in 1..population ({self.population}), got {self.elites!r}")
        if not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"patience must be a positive integer, got {self.patience!r}")
        if not 0 <= self.polish <= 1:
            raise ValueError(f"polish must be a fraction in [0, 1], got {self.polish!r}")
        if not isinstance(self.screen, int) or self.screen < 1:
            raise ValueError(f"screen must be a positive integer (1: no screening), got {self.screen!r}")
        if not 0 <= self.swap <= 1 - self.polish:
            raise ValueError(f"swap must be a fraction in [0, 1 - polish] ({1 - self.polish:g}), got {self.swap!r} "
                             "(polish and swap are shares of one generation: lower one to raise the other)")
        if not (isinstance(self.niche, (int, float)) and 0 <= self.niche < 1):
            raise ValueError(f"niche must be a fraction in [0, 1) (0: the pool is the best designs, however alike), "
                             f"got {self.niche!r}")
        if not (isinstance(self.curvature, (int, float)) and 0 <= self.curvature <= 1):
            raise ValueError(f"curvature must be a weight in [0, 1] (0: rank by the height error alone), "
                             f"got {self.curvature!r}")
        if not isinstance(self.designs, int) or self.designs < 0:
            raise ValueError(f"designs must be a whole number per generation (0: none), got {self.designs!r}")
        if self.surrogate not in SURROGATES:
            raise ValueError(f"surrogate must be one of {', '.join(SURROGATES)}, got {self.surrogate!r}")
        if not 0 <= self.combine <= 1 - self.polish - self.swap:
            raise ValueError(f"combine must be a fraction in [0, 1 - polish - swap] ({1 - self.polish - self.swap:g}), "
                             f"got {self.combine!r} (polish, swap and combine are shares of one generation)")


def design_key(genome: np.ndarray, n: int) -> bytes:
    """The voxels under fibers on each face, packed: equal keys simulate identically."""
    masks = np.zeros((2, n, n), dtype=bool)
    for face in range(2):
        for fiber in genome[face]:
            masks[face] |= fiber_mask(fiber, n)
    return np.packbits(masks).tobytes()


def distinct(keys: list[bytes], count: int, niche: float) -> np.ndarray:
    """Indices of up to ``count`` of the designs whose ``design_key`` are ``keys``, best first, taken in
    order, skipping any whose fiber voxels overlap a taken one's by more than ``niche`` (shared over either's,
    the Jaccard index, on both faces together); niche 0 takes the first ``count``."""
    if niche <= 0 or len(keys) == 0:
        return np.arange(min(count, len(keys)))
    bits = np.unpackbits(np.stack([np.frombuffer(key, np.uint8) for key in keys]), axis=1).astype(bool)
    kept = []
    for i in range(len(keys)):
        if len(kept) == count:
            break
        if kept:
            shared = (bits[kept] & bits[i]).sum(axis=1) / np.maximum((bits[kept] | bits[i]).sum(axis=1), 1)
            if np.any(shared > niche):
                continue
        kept.append(i)
    return np.array(kept, np.int64)


def inert_fiber(n: int) -> np.ndarray:
    """A fiber on no voxel of the disc (the grid's corner point), or None on grids whose corners are inside."""
    return np.zeros(4, np.int64) if not fiber_mask((0, 0, 0, 0), n).any() else None


def axis_fiber(rng: np.random.Generator, n: int) -> np.ndarray:
    """A row or column fiber: at a uniform row, across the whole grid or between two uniform points."""
    line = int(rng.integers(0, n))
    a, b = (0, n - 1) if rng.random() < 0.5 else sorted(rng.integers(0, n, size=2).tolist())
    return np.array([a, line, b, line] if rng.random() < 0.5 else [line, a, line, b], np.int64)


def prior_design(rng: np.random.Generator, k: int, n: int) -> np.ndarray:
    """A fresh design: each fiber a row/column fiber, a uniform one (the paper's), or off the disc."""
    inert = inert_fiber(n)
    genome = np.zeros((2, k, 4), np.int64)
    for face in range(2):
        for f in range(k):
            u = rng.random()
            if u < 0.45:
                genome[face, f] = axis_fiber(rng, n)
            elif u < 0.85 or inert is None:
                genome[face, f] = rng.integers(0, n, size=4)
            else:
                genome[face, f] = inert
    return genome


def extend_to_rim(fiber: np.ndarray, n: int) -> np.ndarray:
    """The fiber's line carried to the grid's edges in both directions (a chord of the disc)."""
    x0, y0, x1, y1 = (float(v) for v in fiber)
    dx, dy = x1 - x0, y1 - y0
    if dx == 0 and dy == 0:
        return fiber.copy()
    ts = []
    for p, d in ((x0, dx), (y0, dy)):
        if d != 0:
            ts += [(0 - p) / d, (n - 1 - p) / d]
    ts.sort()
    # The segment of the line inside the square is between the middle two crossings.
    lo, hi = ts[len(ts) // 2 - 1], ts[len(ts) // 2]
    ends = [x0 + lo * dx, y0 + lo * dy, x0 + hi * dx, y0 + hi * dy]
    return np.clip(np.rint(ends), 0, n - 1).astype(np.int64)


@dataclass
class Guide:
    """Where and how a sheet's shape misses the target, read from the curvature the target still needs.

    A top fiber along a direction curls the sheet up along it (the top face cannot stretch there), a bottom
    fiber curls it down. Hess(target) - Hess(sheet) has two principal values at each voxel; ``lam``
    (2, n, n), 1/m, holds them (the larger first) and ``theta`` (2, n, n) their directions (rad from the x
    axis). A positive one asks for a top fiber along its direction, a negative one for a bottom fiber.
    ``weight`` (2, n, n), lam squared inside the disc and summing to 1, says where the need is greatest.
    """

    weight: np.ndarray
    lam: np.ndarray
    theta: np.ndarray
    hessian: np.ndarray  # (3, n, n): hxx, hyy, hxy, 1/m

    def bend(self, i: int, j: int, u: np.ndarray) -> float:
        """The needed curvature along the unit direction u at voxel (i, j), 1/m."""
        hxx, hyy, hxy = self.hessian[:, i, j]
        return float(u[0] ** 2 * hxx + u[1] ** 2 * hyy + 2 * u[0] * u[1] * hxy)

    def draw(self, rng: np.random.Generator) -> tuple[int, int, int]:
        """(which of the two principal values, i, j), drawn by weight."""
        n = self.weight.shape[1]
        e, cell = divmod(int(rng.choice(self.weight.size, p=self.weight.ravel())), n * n)
        return e, *divmod(cell, n)


def curvature_need(target: np.ndarray, top: np.ndarray | None, voxel_m: float) -> Guide:
    """The guide for a sheet whose top heights are ``top`` (n, n), or for the flat sheet when None."""
    n = target.shape[0]
    disc = disc_mask(n)
    residual = np.nan_to_num(np.where(disc, target - (0.0 if top is None else top), 0.0))
    hxx, hyy, hxy = second_derivatives(residual, disc, 1.0) / voxel_m ** 2
    mean, half = (hxx + hyy) / 2, np.sqrt(((hxx - hyy) / 2) ** 2 + hxy ** 2)
    lam = np.stack([mean + half, mean - half])
    major = 0.5 * np.arctan2(2 * hxy, hxx - hyy)
    theta = np.stack([major, major + np.pi / 2])
    weight = np.where(disc, lam ** 2, 0.0)
    total = weight.sum()
    weight = weight / total if total > 0 else np.broadcast_to(disc, weight.shape) / (2 * disc.sum())
    return Guide(weight, lam, theta, np.stack([hxx, hyy, hxy]))


def trace(guide: Guide, i: int, j: int, u: np.ndarray, n: int) -> np.ndarray:
    """Endpoints of the run through (i, j) along u over which the need along u keeps its sign and at least
    a quarter of its size: the stretch of sheet that asks for this fiber."""
    need = guide.bend(i, j, u)
    disc = disc_mask(n)
    ends = []
    for sign in (-1, 1):
        p = np.array([i, j], float)
        while True:
            q = p + sign * u
            a, b = int(round(q[0])), int(round(q[1]))
            if not (0 <= a < n and 0 <= b < n and disc[a, b]):
                break
            here = guide.bend(a, b, u)
            if here * need <= 0 or abs(here) < 0.25 * abs(need):
                break
            p = q
        ends.append(p)
    return np.clip(np.rint(np.concatenate(ends)), 0, n - 1).astype(np.int64)


def guided_fiber(rng: np.random.Generator, guide: Guide, n: int, snap: bool) -> tuple[int, np.ndarray]:
    """(face, fiber): a fiber through a voxel drawn by the guide, along the direction it asks for (snapped to
    the nearer axis if ``snap``: a straight fiber bends the sheet several times as much as a stepped one),
    on the face it asks for (0 top, 1 bottom)."""
    e, i, j = guide.draw(rng)
    theta = float(guide.theta[e, i, j])
    if snap:
        theta = 0.0 if abs(np.cos(theta)) >= abs(np.sin(theta)) else np.pi / 2
    u = np.array([np.cos(theta), np.sin(theta)])
    move = rng.random()
    if move < 0.5:
        fiber = trace(guide, i, j, u, n)
    else:
        step = rng.uniform(1.5, n / 2) * u
        ends = np.concatenate([np.array([i, j]) - step, np.array([i, j]) + step])
        fiber = np.clip(np.rint(ends), 0, n - 1).astype(np.int64)
    if move > 0.8:
        fiber = extend_to_rim(fiber, n)
    return (0 if guide.lam[e, i, j] > 0 else 1), fiber


def guided_design(rng: np.random.Generator, guide: Guide, k: int, n: int) -> np.ndarray:
    """A fresh design of guided fibers (from the flat sheet's guide: the target's own curvature)."""
    genome = np.zeros((2, k, 4), np.int64)
    inert = inert_fiber(n)
    filled = [0, 0]
    for _ in range(8 * k):
        face, fiber = guided_fiber(rng, guide, n, snap=rng.random() < 0.5)
        if filled[face] < k:
            genome[face, filled[face]] = fiber
            filled[face] += 1
        if min(filled) == k:
            break
    for face in range(2):  # a face the target never asks for keeps its spare slots off the disc
        for f in range(filled[face], k):
            genome[face, f] = inert if inert is not None else rng.integers(0, n, size=4)
    return genome


def pick_fiber(rng: np.random.Generator, genome: np.ndarray, guide: Guide | None, n: int) -> tuple[int, int]:
    """(face, slot) of the fiber to change: where the guide sees the most need, or uniform without one."""
    k = genome.shape[1]
    if guide is None:
        return int(rng.integers(0, 2)), int(rng.integers(0, k))
    weight = guide.weight.sum(axis=0)
    need = np.array([[weight[fiber_mask(f, n)].sum() for f in genome[face]] for face in range(2)]).ravel()
    p = need + 0.25 / (2 * k)  # every fiber stays possible, an inert one included
    slot = int(rng.choice(2 * k, p=p / p.sum()))
    return divmod(slot, k)


def apply_move(move: str, rng: np.random.Generator, genome: np.ndarray, n: int, mate: np.ndarray,
               guide: Guide | None = None) -> np.ndarray:
    """A copy of ``genome`` (2, k, 4) changed by one move; ``mate`` is a second pool design for 'cross';
    ``guide`` (the parent's, or None) steers which fiber changes and where the guided moves put one."""
    child = genome.copy()
    k = genome.shape[1]
    if move in GUIDED and guide is None:
        move = "axis"
    if move in ("add", "add_axis"):  # the fiber the curvature asks for, in place of the face's least needed one
        face, fiber = guided_fiber(rng, guide, n, snap=move == "add_axis")
        weight = guide.weight.sum(axis=0)
        need = [weight[fiber_mask(f, n)].sum() + 1e-3 * rng.random() for f in child[face]]
        child[face, int(np.argmin(need))] = fiber
        return child
    if move == "remove":  # drop the fiber that works against the need where it lies
        e, i, j = guide.draw(rng)
        face = 1 if guide.lam[e, i, j] > 0 else 0
        near = np.zeros((n, n), bool)
        near[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = True
        hits = [f for f in range(k) if (fiber_mask(child[face, f], n) & near).any()]
        inert = inert_fiber(n)
        if hits and inert is not None:
            child[face, hits[int(rng.integers(0, len(hits)))]] = inert
        return child
    face, f = pick_fiber(rng, genome, guide, n)
    fiber = child[face, f]
    if move == "nudge":  # one endpoint by up to two voxels
        end = 2 * int(rng.integers(0, 2))
        step = rng.integers(-2, 3, size=2)
        while not step.any():
            step = rng.integers(-2, 3, size=2)
        fiber[end:end + 2] = np.clip(fiber[end:end + 2] + step, 0, n - 1)
    elif move == "shift":  # the whole fiber by one voxel
        step = rng.integers(-1, 2, size=2)
        while not step.any():
            step = rng.integers(-1, 2, size=2)
        fiber[:] = np.clip(fiber + np.tile(step, 2), 0, n - 1)
    elif move == "snap":  # onto the row or column nearest its direction
        x0, y0, x1, y1 = fiber
        if abs(x1 - x0) >= abs(y1 - y0):
            fiber[1] = fiber[3] = int(round((y0 + y1) / 2))
        else:
            fiber[0] = fiber[2] = int(round((x0 + x1) / 2))
    elif move == "extend":
        fiber[:] = extend_to_rim(fiber, n)
    elif move == "axis":
        fiber[:] = axis_fiber(rng, n)
    elif move == "redraw":  # the paper's mutation: one endpoint anywhere on the grid
        end = 2 * int(rng.integers(0, 2))
        fiber[end:end + 2] = rng.integers(0, n, size=2)
    elif move == "uniform":
        fiber[:] = rng.integers(0, n, size=4)
    elif move == "drop":
        inert = inert_fiber(n)
        fiber[:] = fiber if inert is None else inert
    elif move == "face":  # to the other face, in place of one of its fibers
        g = int(rng.integers(0, k))
        child[1 - face, g], child[face, f] = fiber.copy(), child[1 - face, g].copy()
    elif move == "cross":  # each fiber slot from either design
        take = rng.random((2, k)) < 0.5
        child[take] = mate[take]
    else:
        raise ValueError(f"unknown move {move!r}")
    return child


def neighbours(genome: np.ndarray, n: int) -> np.ndarray:
    """Every one-voxel change of one fiber: each endpoint moved to one of its 8 neighbours, each fiber
    moved whole by one voxel in 8 directions; (M, 2, k, 4), clipped to the grid."""
    steps = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b]
    out = []
    for face in range(2):
        for f in range(genome.shape[1]):
            for offsets in ([a, b, 0, 0] for a, b in steps), ([0, 0, a, b] for a, b in steps), \
                           ([a, b, a, b] for a, b in steps):
                for off in offsets:
                    child = genome.copy()
                    child[face, f] = np.clip(child[face, f] + off, 0, n - 1)
                    out.append(child)
    return np.stack(out)


def changed_slot(child: np.ndarray, parent: np.ndarray) -> tuple[int, int] | None:
    """(face, slot) of the one fiber in which ``child`` differs from ``parent`` (2, k, 4), or None."""
    differ = np.argwhere(np.any(child != parent, axis=-1))
    return (int(differ[0, 0]), int(differ[0, 1])) if len(differ) == 1 else None


def output_voxels(n: int) -> np.ndarray:
    """Indices into the disc's voxels (row-major) at which the surrogate's and the combinations' errors are
    read: all of them, or SWAP_OUTPUTS spread evenly over a large disc."""
    q = int(disc_mask(n).sum())
    return np.linspace(0, q - 1, min(q, SWAP_OUTPUTS)).astype(int)


def flattener(evaluator: Evaluator, outputs: np.ndarray):
    """What the error ignores, removed from heights (..., q') at ``outputs``: the best plane for aligned
    targets, nothing for the literal Eq. 1. Linear, so it commutes with sums of changes."""
    n = evaluator.spec.diameter_voxels
    if evaluator.align == "plane":
        basis = plane_basis(n, disc_mask(n))[outputs]
        return lambda v: remove_plane(v, basis)
    return lambda v: v


@dataclass
class Changes:
    """The simulated one-fiber changes of ``base`` (2, k, 4), a trial's best design: replacing fiber
    ``slots`` (M, 2: face, slot) by ``fibers`` (M, 4) changed its heights at the output voxels by ``delta``
    (M, q') float32, metres. Exact for the base they were simulated on; carried to a new base for the fibers
    it kept (interactions between fibers then neglected)."""

    base: np.ndarray
    slots: np.ndarray
    fibers: np.ndarray
    delta: np.ndarray

    def knows(self, children: np.ndarray) -> list[bool]:
        """For each of ``children`` (M, 2, k, 4): whether the one change that makes it from the base is kept."""
        known = set(map(tuple, np.concatenate([self.slots, self.fibers], axis=1).tolist()))
        slots = [changed_slot(child, self.base) for child in children]
        return [s is not None and (*s, *child[s].tolist()) in known for s, child in zip(slots, children)]

    def add(self, slots, fibers, delta):
        """Keep more changes (slots (M, 2), fibers (M, 4), delta (M, q')), the latest COMBINE_MEMORY."""
        self.slots = np.concatenate([self.slots, np.reshape(slots, (-1, 2))])[-COMBINE_MEMORY:]
        self.fibers = np.concatenate([self.fibers, np.reshape(fibers, (-1, 4))])[-COMBINE_MEMORY:]
        self.delta = np.concatenate([self.delta, np.asarray(delta, np.float32)])[-COMBINE_MEMORY:]

    def rebase(self, base: np.ndarray) -> Changes:
        """The changes as seen from a new best design. If it is one of them, those of its fiber become
        exact differences; the others keep their fiber's changes, and a change it already holds goes."""
        differ = np.any(base != self.base, axis=-1)
        face, slot = self.slots[:, 0], self.slots[:, 1]
        keep, delta = ~differ[face, slot], self.delta.copy()
        made = changed_slot(base, self.base)
        if made is not None:
            on = (face == made[0]) & (slot == made[1])
            hit = np.flatnonzero(on & np.all(self.fibers == base[made], axis=1))
            if len(hit):
                delta[on] -= delta[hit[-1]]
                keep |= on
        keep &= ~np.all(self.fibers == base[face, slot], axis=1)
        return Changes(base.copy(), self.slots[keep], self.fibers[keep], delta[keep])


def combined_children(changes: Changes, residual: np.ndarray, count: int) -> list[np.ndarray]:
    """Up to ``count`` designs, each the base with two to COMBINE_DEPTH of the changes (one per fiber
    slot), ranked by how close their summed heights change brings ``residual`` (q': base heights less
    target, what the error ignores removed, as from the changes) to zero in L1. Every pair is scored (on
    this sheet a change that alone makes things worse often completes another); the best pairs are then
    carried on greedily, a change at a time, while the prediction improves."""
    m = len(changes.slots)
    if m < 2 or count <= 0:
        return []
    k = changes.base.shape[1]
    slot_ids = changes.slots[:, 0] * k + changes.slots[:, 1]
    after = residual[None] + changes.delta  # (m, q')
    pairs = np.full((m, m), np.inf, np.float32)
    for i in range(m - 1):
        pairs[i, i + 1:] = np.abs(after[i][None] + changes.delta[i + 1:]).sum(axis=1)
    pairs[slot_ids[:, None] == slot_ids[None, :]] = np.inf
    ranked = []  # (predicted L1, chosen change indices)
    for flat in np.argsort(pairs, axis=None, kind="stable")[:count]:
        i, j = divmod(int(flat), m)
        if not np.isfinite(pairs[i, j]):
            break
        chosen, score, r = [i, j], pairs[i, j], after[i] + changes.delta[j]
        ranked.append((score, list(chosen)))
        for _ in range(COMBINE_DEPTH - 2):
            more = np.abs(r[None] + changes.delta).sum(axis=1)
            more[np.isin(slot_ids, slot_ids[chosen])] = np.inf
            g = int(np.argmin(more))
            if not more[g] < score:
                break
            chosen, score, r = chosen + [g], more[g], r + changes.delta[g]
            ranked.append((score, list(chosen)))
    ranked.sort(key=lambda item: item[0])
    children = []
    for _, chosen in ranked[:count]:
        child = changes.base.copy()
        for c in chosen:
            child[tuple(changes.slots[c])] = changes.fibers[c]
        children.append(child)
    return children


def swap_catalog(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    """(size, 4) candidate fibers: half drawn as the paper draws them, half rows and columns, and the
    inert fiber (a swap to it drops a fiber) where the grid has one."""
    half = size // 2
    fibers = np.concatenate([rng.integers(0, n, size=(half, 4)), [axis_fiber(rng, n) for _ in range(size - half)]])
    inert = inert_fiber(n)
    if inert is not None:
        fibers[0] = inert
    return fibers.astype(np.int64)


def fiber_effects(model: ShapeModel, phi: np.ndarray, outputs: np.ndarray, flatten) -> np.ndarray:
    """float32 (2, C, q'): the change the model predicts in the heights at the disc voxels ``outputs`` when
    fibers whose features on one face are ``phi`` (C, b) are laid on the top face (0) or the bottom one (1);
    ``flatten`` removes from heights (..., q') what the error ignores (a plane, for aligned targets;
    nothing, for the literal Eq. 1)."""
    b = phi.shape[1]
    return np.stack([flatten(model.change(phi, slice(f * b, (f + 1) * b), outputs))
                     for f in range(2)]).astype(np.float32)


def swap_children(model: ShapeModel, genome: np.ndarray, residual: np.ndarray, fibers: np.ndarray,
                  gain: np.ndarray, outputs: np.ndarray, flatten, n: int, count: int) -> list[np.ndarray]:
    """Up to ``count`` children of ``genome`` (2, k, 4), each with one fiber replaced by one of ``fibers``
    (C, 4), whose effects are ``gain`` (``fiber_effects``): the replacements the linear model predicts
    closest to the target, after the best SWAP_GREEDY of them carried on greedily to SWAP_DEPTH
    replacements (each child of a chain given). ``residual`` (q',) is the parent's simulated heights less
    the target's at the disc voxels ``outputs``, metres; ``flatten`` as for ``fiber_effects``."""
    lose = np.stack([fiber_effects(model, fiber_features(genome[f], n), outputs, flatten)[f]
                     for f in range(2)])  # (2, k, q')
    residual = flatten(residual).astype(np.float32)

    def scores(r):
        """(2, k, C): the predicted L1 miss of each (face, slot, catalog fiber) replacement from residual r."""
        base = r[None, None, :] - lose  # (2, k, q')
        return np.abs(base[:, :, None, :] + gain[:, None, :, :]).sum(axis=-1)

    first = scores(residual)
    order = np.argsort(first, axis=None, kind="stable")[:count]
    picks = [np.unravel_index(int(i), first.shape) for i in order]
    children = []
    for f, s, c in picks[:SWAP_GREEDY]:
        child, r, done = genome.copy(), residual - lose[f, s] + gain[f, c], np.zeros(first.shape[:2], bool)
        child[f, s], done[f, s] = fibers[c], True
        for _ in range(SWAP_DEPTH - 1):
            more = scores(r)
            more[done] = np.inf  # each further swap replaces another fiber
            g, t, d = np.unravel_index(int(np.argmin(more)), more.shape)
            child = child.copy()
            child[g, t], done[g, t] = fibers[d], True
            r = r - lose[g, t] + gain[g, d]
            children.append(child)
    for f, s, c in picks:
        child = genome.copy()
        child[f, s] = fibers[c]
        children.append(child)
    return children


def designed(base: np.ndarray, residual: np.ndarray, fibers: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """A design laid fiber by fiber into ``base`` (2, k, 4), a design with no fiber on the disc, by the
    surrogate: each step adds the catalog fiber (``fibers`` (C, 4), effects ``gain`` from ``fiber_effects``)
    on a face with a free slot that the model predicts leaves the least L1 miss, until none lowers it; then
    two sweeps that replace each fiber in turn by the best one for it. ``residual`` (q',) is the model's
    heights of ``base`` less the target's, flattened as ``gain`` is. Slots left free keep base's fibers."""
    genome = base.copy()
    k = base.shape[1]
    chosen = -np.ones((2, k), np.int64)
    r = residual.astype(np.float32)
    for _ in range(2 * k):
        miss = np.abs(r[None, None] + gain).sum(axis=-1)  # (2, C)
        miss[(chosen >= 0).all(axis=1)] = np.inf
        f, c = np.unravel_index(int(np.argmin(miss)), miss.shape)
        if not miss[f, c] < np.abs(r).sum():
            break
        slot = int(np.argmax(chosen[f] < 0))
        chosen[f, slot], r = c, r + gain[f, c]
    for _ in range(2):
        for f, slot in zip(*np.nonzero(chosen >= 0)):
            without = r - gain[f, chosen[f, slot]]
            chosen[f, slot] = int(np.argmin(np.abs(without[None] + gain[f]).sum(axis=-1)))
            r = without + gain[f, chosen[f, slot]]
    for f, slot in zip(*np.nonzero(chosen >= 0)):
        genome[f, slot] = fibers[chosen[f, slot]]
    return genome


@dataclass
class MemeticState:
    """Per trial (T): the pool (T, m, 2, k, 4) with its ranking scores (T, m; ``Memetic._ranks``, the errors when
    the curvature weight is 0) and tops (T, m, n, n); the best so far by error;
    each move's decayed successes and uses (T, len(MOVES)); generations since the best improved; RNGs,
    history and the memo (design key -> error) of every sheet simulated."""

    generation: int
    pool: list
    pool_errors: list
    pool_tops: list
    best_genomes: np.ndarray
    best_errors: np.ndarray
    best_tops: np.ndarray
    successes: np.ndarray
    uses: np.ndarray
    stall: np.ndarray
    rngs: list
    history: list
    memo: list
    evaluations: int
    pending: list | None = None  # a proposed generation's (kids, parents, moves, features) per trial
    data: list | None = None  # per trial: the surrogate's (features float16 (m, p), disc heights float32 (m, q))
    changes: list | None = None  # per trial: the best design's simulated one-fiber ``Changes``, or None


class Memetic:
    name = "memetic"

    def __init__(self, config: MemeticConfig, initial: np.ndarray | None = None):
        """initial: designs (j, 2, k, 4) that every trial's first generation simulates before its fresh ones,
        for example a learned policy's design to refine; j must not exceed the population."""
        self.config = config
        self.initial = None
        if initial is not None:
            initial = np.asarray(initial, dtype=np.int64)
            if initial.ndim == 3:
                initial = initial[None]
            k = config.fibers_per_face
            if initial.ndim != 4 or initial.shape[1:] != (2, k, 4):
                raise ValueError(f"initial designs must have shape (j, 2, {k}, 4), got {initial.shape}")
            if len(initial) > config.population:
                raise ValueError(f"{len(initial)} initial designs do not fit a generation of {config.population}")
            self.initial = initial

    @property
    def new_per_generation(self) -> int:
        return self.config.population

    def _weights(self, successes, uses):
        # Each move's success rate, shrunk toward the rate of all moves: a move seldom tried is neither
        # favoured nor starved, and once nothing succeeds the weights even out.
        overall = (successes.sum() + 0.1) / (uses.sum() + 1.0)
        rate = (successes + overall) / (uses + 1.0)
        p = rate / rate.sum()
        return (1 - FLOOR * len(MOVES)) * p + FLOOR

    def _fresh(self, rng, flat: Guide, n):
        """A design from no parent: a third drawn as the paper's GA draws them (endpoints uniform), a third
        from the row/column prior, a third laid along the target's own curvature. Weak stepped fibers suit
        shallow targets, straight ones deep ones; selection keeps what fits."""
        k, u = self.config.fibers_per_face, rng.random()
        if u < 1 / 3:
            return rng.integers(0, n, size=(2, k, 4))
        return prior_design(rng, k, n) if u < 2 / 3 else guided_design(rng, flat, k, n)

    def _children(self, t, state, evaluator, count, model=None):
        """count new designs for trial t and, for each, its parent (-1: fresh) and the moves used; ``model``,
        the trial's surrogate, proposes the swaps."""
        c, rng, memo = self.config, state.rngs[t], state.memo[t]
        n, voxel = evaluator.spec.diameter_voxels, evaluator.spec.voxel_size_m
        flat = curvature_need(evaluator.target, None, voxel)
        pool, errors = state.pool[t], state.pool_errors[t]
        order = np.argsort(errors, kind="stable")
        weights = self._weights(state.successes[t], state.uses[t])
        guides = {}
        kids, parents, moves, kinds, seen = [], [], [], [], set()

        def take(child, parent, used, kind=MOVED) -> bool:
            """Add the child unless its sheet was simulated already or is in this generation."""
            key = design_key(child, n)
            if key in memo or key in seen:
                return False
            seen.add(key)
            kids.append(child)
            parents.append(parent)
            moves.append(used)
            kinds.append(kind)
            return True

        if state.generation < 0 and self.initial is not None:
            for child in self.initial:
                take(child, -1, [])
        if len(pool):
            best = int(order[0])
            if c.combine > 0:
                self._combine(t, state, evaluator, best, int(c.combine * c.population), take)
            # The best's untried one-voxel neighbours, in a random order, fill the polish share.
            polish = len(kids) + int(c.polish * count)
            near = neighbours(pool[best], n)
            near = near[rng.permutation(len(near))]
            changes = self._kept_changes(state, t, best)
            if changes is not None and len(changes.slots):
                # Those whose change is not yet known first: each one simulated is a change to combine.
                near = near[np.argsort(changes.knows(near), kind="stable")]
            for child in near:
                if len(kids) >= polish:
                    break
                take(child, best, [])
        catalog = None
        if model is not None and (c.designs or (c.swap > 0 and len(pool))):
            catalog = self._catalog(rng, evaluator, model)  # one a generation: its effects cost the most
        if catalog is not None and c.swap > 0 and len(pool):
            self._swaps(t, state, evaluator, model, order, int(c.swap * count), take, catalog)
        if catalog is not None and c.designs:
            self._designs(t, state, evaluator, model, c.designs, take, catalog)
        while len(kids) < count:
            for _ in range(100):
                if len(pool) == 0:
                    child, parent, used = self._fresh(rng, flat, n), -1, []
                else:
                    # Rank-biased parent: the best is drawn most, the last of the pool least.
                    parent = int(order[int(len(order) * rng.random() ** 2)])
                    if parent not in guides:
                        guides[parent] = curvature_need(evaluator.target, state.pool_tops[t][parent], voxel)
                    mate = pool[int(rng.integers(0, len(pool)))]
                    chain = 1 + int(rng.random() < 0.4) + int(rng.random() < 0.15)
                    used = [int(i) for i in rng.choice(len(MOVES), size=chain, p=weights)]
                    child = pool[parent]
                    for i in used:
                        child = apply_move(MOVES[i], rng, child, n, mate, guides[parent])
                if take(child, parent, used):
                    break
            else:  # a pool whose every neighbour was simulated already: a fresh design instead
                take(self._fresh(rng, flat, n), -1, [])
        return np.stack(kids), parents, moves, np.array(kinds)

    @staticmethod
    def _kept_changes(state, t, best) -> Changes | None:
        """Trial t's kept changes if they are of pool design ``best`` (a state from before combining has none)."""
        changes = (getattr(state, "changes", None) or [None] * (t + 1))[t]
        return changes if changes is not None and np.array_equal(changes.base, state.pool[t][best]) else None

    def _combine(self, t, state, evaluator, best, quota, take):
        """Offer ``take`` up to ``quota`` combinations of the best design's simulated one-fiber changes."""
        changes = self._kept_changes(state, t, best)
        if changes is None:
            return
        n = evaluator.spec.diameter_voxels
        outputs = output_voxels(n)
        disc = disc_mask(n)
        flatten = flattener(evaluator, outputs)
        residual = flatten((state.pool_tops[t][best][disc] - evaluator.target[disc])[outputs]).astype(np.float32)
        flat = Changes(changes.base, changes.slots, changes.fibers, flatten(changes.delta).astype(np.float32))
        given = 0
        for child in combined_children(flat, residual, 2 * quota):
            if given >= quota:
                break
            given += take(child, best, [], kind=COMBINED)

    @staticmethod
    def _catalog(rng, evaluator, model) -> tuple[np.ndarray, np.ndarray]:
        """A fresh catalog of SWAP_FIBERS fibers (C, 4) and the effects the model predicts for them
        (``fiber_effects``), for the generation's swaps and designs."""
        n = evaluator.spec.diameter_voxels
        outputs = output_voxels(n)
        fibers = swap_catalog(rng, n, SWAP_FIBERS)
        return fibers, fiber_effects(model, fiber_features(fibers, n), outputs, flattener(evaluator, outputs))

    def _swaps(self, t, state, evaluator, model, order, quota, take, catalog):
        """Offer ``take`` up to ``quota`` swap children: half of the best pool design, the rest of the next
        two; ``catalog`` from ``_catalog``."""
        n = evaluator.spec.diameter_voxels
        disc = disc_mask(n)
        outputs = output_voxels(n)
        target = evaluator.target[disc][outputs]
        flatten = flattener(evaluator, outputs)
        fibers, gain = catalog
        parents = [int(j) for j in order[:3]]
        shares = [quota - quota // 2] + [quota // 2 // max(len(parents) - 1, 1)] * (len(parents) - 1)
        for j, share in zip(parents, shares):
            genome = state.pool[t][j]
            # The parent's own fibers moved by a voxel join the catalog, so that a swap pair can be a
            # one-voxel fix and a second change together.
            local = np.unique(neighbours(genome, n).reshape(-1, 4), axis=0)
            own = np.concatenate([gain, fiber_effects(model, fiber_features(local, n), outputs, flatten)], axis=1)
            residual = state.pool_tops[t][j][disc][outputs] - target
            given = 0
            for child in swap_children(model, genome, residual, np.concatenate([fibers, local]), own, outputs,
                                       flatten, n, 2 * share):
                if given >= share:
                    break
                given += take(child, j, [], kind=SWAPPED)

    def _designs(self, t, state, evaluator, model, quota, take, catalog):
        """Offer ``take`` up to ``quota`` designs laid from no fibers by the surrogate, each from a random
        half of the generation's ``catalog``, so that they differ."""
        n, k, rng = evaluator.spec.diameter_voxels, self.config.fibers_per_face, state.rngs[t]
        disc = disc_mask(n)
        outputs = output_voxels(n)
        fibers, gain = catalog
        inert = inert_fiber(n)
        empty = np.tile(inert if inert is not None else fibers[0], (2, k, 1))
        bare = model.predict(bond_features(empty[None], n))[0]
        residual = flattener(evaluator, outputs)(bare[outputs] - evaluator.target[disc][outputs])
        for _ in range(quota):
            half = rng.random(len(fibers)) < 0.5
            take(designed(empty, residual, fibers[half], gain[:, half]), -1, [], kind=SWAPPED)

    def start(self, evaluator: Evaluator) -> MemeticState:
        return self.step(self.start_state(evaluator), evaluator)

    def start_state(self, evaluator: Evaluator) -> MemeticState:
        """The state before the first generation: empty pools, whose first proposal is all fresh designs."""
        c, n = self.config, evaluator.spec.diameter_voxels
        T, k, m = c.trials, c.fibers_per_face, len(MOVES)
        if self.initial is not None and np.any((self.initial < 0) | (self.initial >= n)):
            raise ValueError(f"an initial design has an endpoint off the {n}-voxel grid")
        empty = [np.zeros((0, 2, k, 4), np.int64) for _ in range(T)]
        state = MemeticState(-1, empty, [np.zeros(0) for _ in range(T)], [np.zeros((0, n, n)) for _ in range(T)],
                             np.zeros((T, 2, k, 4), np.int64), np.full(T, np.inf), np.zeros((T, n, n)),
                             np.zeros((T, m)), np.zeros((T, m)), np.zeros(T, np.int64),
                             trial_rngs(c.seed, T, c.first_trial), [],
                             [{} for _ in range(T)], 0)
        return state

    def step(self, state: MemeticState, evaluator: Evaluator) -> MemeticState:
        kids = self.propose(state, evaluator)
        return self.absorb(state, evaluator(kids), evaluator.spec.diameter_voxels)

    def propose(self, state: MemeticState, evaluator: Evaluator) -> np.ndarray:
        """The next generation's designs, (trials * population, 2, k, 4); ``absorb`` takes their scores.
        The split lets one simulator batch serve several searches (several targets, in a study)."""
        c, n = self.config, evaluator.spec.diameter_voxels
        if state.data is None:
            state.data = [None] * c.trials
        state.pending = []
        for t in range(c.trials):
            data = state.data[t]
            screening = (c.screen > 1 and (len(state.pool[t]) or c.designs) and data is not None
                         and len(data[0]) >= self._needs())
            model = self._model(data, n) if screening else None
            kids, parents, moves, kinds = self._children(t, state, evaluator, c.screen * c.population if screening
                                                         else c.population, model)
            features = bond_features(kids, n) if c.screen > 1 else None
            if screening:
                pick = self._screen(t, state, evaluator, model, kids, parents, features, kinds)
                kids, features = kids[pick], features[pick]
                parents, moves = [parents[i] for i in pick], [moves[i] for i in pick]
            state.pending.append((kids, parents, moves, features))
        return np.concatenate([kids for kids, *_ in state.pending])

    def _needs(self) -> int:
        """Simulated sheets a trial's surrogate needs before it screens: the plate fits two numbers, so one
        generation; the learned model thousands, so two."""
        return self.config.population * (2 if self.config.surrogate == "learned" else 1)

    def _model(self, data, n: int):
        x, y = data
        kind = self.config.surrogate
        if kind == "learned":
            return ShapeModel(x, y)
        plate = PlateModel(x, y, n)
        return plate if kind == "plate" else Blend(plate, ShapeModel(x, y), x, y)

    def _screen(self, t, state, evaluator, model, kids, parents, features, kinds) -> np.ndarray:
        """Indices of the population candidates to simulate: every combination (built on simulated changes,
        so better predicted than the surrogate could); the swap share of the generation from the swap
        candidates, by the surrogate; the rest from the other candidates, the surrogate's best and EXPLORE of
        them drawn from the others. The swaps were chosen by the same model, so their predictions are
        biased low: ranked among the others they would crowd out the one-voxel fixes near a good design."""
        c, n = self.config, evaluator.spec.diameter_voxels
        heights = model.predict(features)
        parents = np.array(parents)
        have = parents >= 0
        if have.any():
            # A child is its parent's simulated shape plus the model's change between the two.
            pool = state.pool[t]
            offset = disc_heights(state.pool_tops[t]) - model.predict(bond_features(pool, n))
            heights[have] += offset[parents[have]]
        errors = simulation_error(full_tops(heights, n), evaluator.target, align=evaluator.align)
        order = np.argsort(errors, kind="stable")
        combined = np.flatnonzero(kinds == COMBINED)
        order = order[kinds[order] != COMBINED]
        swaps = kinds[order] == SWAPPED
        ranked = order[swaps]
        own = np.concatenate([combined, ranked[:int(round(c.swap * c.population))]]).astype(int)
        order = np.concatenate([order[~swaps], ranked[len(own) - len(combined):]])  # leftover swaps last
        count = c.population - len(own)
        trusted = int(round((1 - EXPLORE) * count))
        rest = state.rngs[t].choice(order[trusted:], size=count - trusted, replace=False)
        return np.sort(np.concatenate([own, order[:trusted], rest]))

    def absorb(self, state: MemeticState, scores, n: int) -> MemeticState:
        c = self.config
        made, state.pending = state.pending, None
        if getattr(state, "changes", None) is None:  # a state from before combining had none
            state.changes = [None] * c.trials
        state.successes *= DECAY
        state.uses *= DECAY
        curvature = scores.curvature() if c.curvature > 0 else None
        for t, (kids, parents, moves, features) in enumerate(made):
            part = slice(t * c.population, (t + 1) * c.population)
            errors, tops = scores.errors[part], scores.tops[part]
            ranks = self._ranks(errors, None if curvature is None else curvature[part])
            if c.screen > 1:
                ok = np.isfinite(errors)
                x, y = features[ok].astype(np.float16), disc_heights(tops[ok])
                if state.data[t] is not None:
                    x, y = np.concatenate([state.data[t][0], x]), np.concatenate([state.data[t][1], y])
                state.data[t] = (x[-MEMORY:], y[-MEMORY:])
            keys = [design_key(kid, n) for kid in kids]
            for key, err in zip(keys, errors):
                state.memo[t][key] = float(err)
            if c.combine > 0:
                self._record_changes(state, t, kids, parents, errors, tops, n)
            for parent, used, rank in zip(parents, moves, ranks):
                if parent >= 0:
                    won = float(rank < state.pool_errors[t][parent])
                    for i in used:
                        state.uses[t, i] += 1.0 / len(used)
                        state.successes[t, i] += won / len(used)
            self._select(state, t, kids, keys, ranks, errors, tops)
            if c.combine > 0 and state.changes[t] is not None:
                # The pool is sorted, so its first design is the best, which the next generation combines on.
                state.changes[t] = state.changes[t].rebase(state.pool[t][0]) if len(state.pool[t]) else None
        state.generation += 1
        state.evaluations += len(scores.errors)
        record_history(state.history, state.generation, state.best_errors,
                       np.stack([scores.errors[t * c.population:(t + 1) * c.population] for t in range(c.trials)]),
                       state.evaluations)
        return state

    def _ranks(self, errors: np.ndarray, curvature: np.ndarray | None) -> np.ndarray:
        """The score the pool is ranked by: error^(1 - w) * curvature^w (inf where the sheet diverged); the
        error itself when w is 0 (``curvature`` None)."""
        if curvature is None:
            return errors
        w = self.config.curvature
        return errors ** (1 - w) * curvature ** w  # a diverged sheet's error and curvature are both inf

    def _record_changes(self, state, t, kids, parents, errors, tops, n):
        """Keep the exact heights change of every simulated child that differs from the best design in one
        fiber."""
        if not len(state.pool[t]):
            return
        best = int(np.argmin(state.pool_errors[t]))
        base, changes = state.pool[t][best], state.changes[t]
        if changes is None or not np.array_equal(changes.base, base):
            changes = Changes(base.copy(), np.zeros((0, 2), np.int64), np.zeros((0, 4), np.int64),
                              np.zeros((0, len(output_voxels(n))), np.float32))
        slots = [changed_slot(kid, base) if parent == best and np.isfinite(err) else None
                 for kid, parent, err in zip(kids, parents, errors)]
        one = [i for i, slot in enumerate(slots) if slot is not None]
        if one:
            outputs = disc_mask(n).ravel().nonzero()[0][output_voxels(n)]
            heights = tops.reshape(len(tops), -1)[:, outputs]
            here = state.pool_tops[t][best].ravel()[outputs]
            changes.add([slots[i] for i in one], [kids[i][slots[i]] for i in one], heights[one] - here)
        state.changes[t] = changes

    def _select(self, state, t, kids, keys, ranks, errors, tops):
        """(pool + children) -> the best ``elites`` by rank (all distinct, since every child is new); the best so
        far by error; restart when it stalls."""
        genomes = np.concatenate([state.pool[t], kids])
        errs = np.concatenate([state.pool_errors[t], ranks])
        tps = np.concatenate([state.pool_tops[t], tops])
        order = np.argsort(errs, kind="stable")
        order = order[np.isfinite(errs[order])]
        # The children's keys are the memo's; only the pool's few are made here.
        keys = [design_key(g, state.pool_tops[t].shape[-1]) for g in state.pool[t]] + list(keys)
        keep = order[distinct([keys[i] for i in order], self.config.elites, self.config.niche)]
        best = int(np.argmin(errors))
        if errors[best] < state.best_errors[t]:
            state.best_errors[t], state.best_genomes[t], state.best_tops[t] = errors[best], kids[best], tops[best]
            state.stall[t] = 0
        else:
            state.stall[t] += 1
        if state.stall[t] >= self.config.patience:
            # Start the pool afresh: the next generation is all fresh designs; the best stays in best_*.
            keep = keep[:0]
            state.stall[t] = 0
            state.successes[t] = 0
            state.uses[t] = 0
        state.pool[t], state.pool_errors[t], state.pool_tops[t] = genomes[keep], errs[keep], tps[keep]

    def best(self, state: MemeticState) -> list[dict]:
        return kept_best(state)
