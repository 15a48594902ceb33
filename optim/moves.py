"""The memetic search's moves: ways to change one design into another that use the problem's structure.

On this voxel sheet only a face-connected chain of fiber voxels carries tension, so an axis-aligned fiber is
one continuous strain limiter while a stepped one is several short pieces joined through soft voxels. Hence,
beside the paper's endpoint redraw, there are moves that snap a fiber onto a row or a column, extend it to
the rim, lay a fresh row or column fiber, nudge one endpoint or the whole fiber by a voxel or two, drop a
fiber off the disc, move it to the other face, and recombine two designs fiber by fiber. Three more are
steered by a curvature guide (``curvature_need``): a top fiber curls the sheet up along itself and a bottom
fiber down, so the principal curvatures the target still lacks say where a fiber is missing, on which face
and along which direction, or which fiber works against it. Also here: the priors fresh designs are drawn
from (evenly spaced parallel chords among them), and every one-voxel neighbour of a design.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.fibers import fiber_mask
from sim.grid import disc_mask

from .evaluate import second_derivatives

MOVES = ("nudge", "shift", "snap", "extend", "axis", "redraw", "uniform", "drop", "face", "cross", "add", "add_axis",
         "remove", "merge")
# Moves that pick their own fiber from the guide; the others change a fiber drawn by the guide's weights.
GUIDED = ("add", "add_axis", "remove")
# The share of a target that its best quadric must explain for ``even_lattices`` to lay its textbook layouts.
EVEN_FIT = 0.95
# How far (degrees) the quadric's directions may lie from the axes for ``even_lattices`` to try rows and
# columns before chords along those directions.
SNAP_DEGREES = 15.0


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


@dataclass
class Quadric:
    """The best quadric h = a x^2 + b y^2 + c x y + (a plane) through a target's heights on the disc: the
    uniform curvature a design of parallel chords gives. ``values`` (2,), 1/voxel^2 times metres, ascending,
    and ``vectors`` (2, 2), columns, (x, y) in the grid's axes: its principal curvatures and directions;
    ``fit``: the share of what a plane leaves of the target that the quadric explains (R^2, 0..1)."""

    values: np.ndarray
    vectors: np.ndarray
    fit: float


def target_quadric(target: np.ndarray) -> Quadric:
    """The ``Quadric`` of a target (n, n), metres, NaN off the disc."""
    n = target.shape[0]
    inside = disc_mask(n) & np.isfinite(target)
    i, j = np.nonzero(inside)
    x, y, h = i - (n - 1) / 2, j - (n - 1) / 2, target[inside]
    plane = np.stack([x, y, np.ones_like(x)], axis=1)
    full = np.concatenate([np.stack([x * x, y * y, x * y], axis=1), plane], axis=1)
    coef = np.linalg.lstsq(full, h, rcond=None)[0]
    left = ((plane @ np.linalg.lstsq(plane, h, rcond=None)[0] - h) ** 2).sum()
    fit = 1.0 - ((full @ coef - h) ** 2).sum() / left if left > 0 else 0.0
    values, vectors = np.linalg.eigh(np.array([[2 * coef[0], coef[2]], [coef[2], 2 * coef[1]]]))
    return Quadric(values, vectors, float(np.clip(fit, 0.0, 1.0)))


def lattice_design(rng: np.random.Generator, quadric: Quadric, k: int, n: int) -> np.ndarray:
    """A fresh design of evenly spaced parallel chords on each face, the classic layout for a sheet bent one
    way by each face (the paper's hand saddle is three rows over three columns), read from the target's
    best quadric (``target_quadric``): its positive principal curvature asks for top chords along its
    direction, its negative one for bottom chords. It is followed as often as it explains the target (its
    ``fit``); otherwise a face gets a random direction. A face gets chords three times as often as its share
    of the squared principal curvatures (a face the target never asks for gets none), 1 to k of them,
    spaced about the grid's width over their number plus one with a random spread and offset, snapped to
    the nearer axis half the time (a straight fiber bends the sheet several times as much as a stepped
    one). Spare slots lie off the disc."""
    values, vectors = quadric.values, quadric.vectors
    squares = float((values ** 2).sum())
    genome = np.zeros((2, k, 4), np.int64)
    inert = inert_fiber(n)
    centre = (n - 1) / 2
    for face in range(2):  # the top face takes the larger curvature (eigh's last), the bottom the smaller
        value, vector = (values[1], vectors[:, 1]) if face == 0 else (-values[0], vectors[:, 0])
        if squares > 0 and rng.random() < quadric.fit:
            theta, share = float(np.arctan2(vector[1], vector[0])), max(float(value), 0.0) ** 2 / squares
        else:
            theta, share = rng.uniform(0.0, np.pi), 0.5
        if rng.random() < 0.5:
            theta = 0.0 if abs(np.cos(theta)) >= abs(np.sin(theta)) else np.pi / 2
        count = int(rng.integers(1, k + 1)) if rng.random() < 3 * share else 0
        spacing = n / (count + 1) * rng.uniform(0.7, 1.3)
        offset = rng.uniform(-0.5, 0.5) * spacing
        u, normal = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
        for slot in range(k):
            if slot < count:
                p = centre + (offset + (slot - (count - 1) / 2) * spacing) * normal
                genome[face, slot] = extend_to_rim(np.concatenate([p - u, p + u]), n)
            else:
                genome[face, slot] = inert if inert is not None else rng.integers(0, n, size=4)
    return genome


def even_lattices(quadric: Quadric, k: int, n: int) -> list[np.ndarray]:
    """Every layout of evenly spaced full chords that the target's best quadric asks for, in the order to
    try them: the textbook designs, one sheet each, where ``lattice_design`` draws a random spread and
    offset. ``count`` chords on a face are spaced n / (count + 1) apart: as rows or columns at
    int(i n / (count + 1)), i = 1..count, as a designer spaces them by hand (the paper's saddle is rows 12,
    25 and 37 of 50), and along the quadric's own directions at the same spacing about the grid's centre.
    The top face follows the positive principal curvature and the bottom face the negative one, as in
    ``lattice_design`` (snapped, the top takes the nearer axis and the bottom the other); a face with under
    a sixth of the squared curvatures gets none. Count pairs come in the order of how near their ratio is
    to the ratio of the two curvatures, the fewer fibers first. Where the directions lie within
    ``SNAP_DEGREES`` of the axes, every pair's snapped layout comes before those along the quadric's own
    directions (a straight fiber bends the sheet several times as much as a stepped one); further off, the
    quadric's come first, since chords along the wrong axes bend the sheet the wrong way. None when the
    quadric explains under ``EVEN_FIT`` of the target: a sheet bent by a few random fibers is nearly a
    quadric as often as not (R^2 of 0.8 or more for 58 % of them on the 25-voxel sheet, 0.95 for 11 %), and
    there these layouts take sheets from the search's other fresh designs and cost it at small budgets
    (bench/NOTES.md, "The textbook layouts first")."""
    values, vectors = quadric.values, quadric.vectors
    squares = float((values ** 2).sum())
    inert = inert_fiber(n)
    if squares == 0 or quadric.fit < EVEN_FIT or inert is None:
        return []
    bends = [max(float(values[1]), 0.0), max(float(-values[0]), 0.0)]
    counts = [range(1, k + 1) if b * b >= squares / 6 else range(0, 1) for b in bends]
    ratio = np.log(bends[0] / bends[1]) if min(bends) > 0 else 0.0
    pairs = sorted(((a, b) for a in counts[0] for b in counts[1] if a + b),
                   key=lambda p: (abs(np.log(p[0] / p[1]) - ratio) if min(p) else 0.0, sum(p), p))
    thetas = [float(np.arctan2(vectors[1, i], vectors[0, i])) for i in (1, 0)]
    top = 0.0 if abs(np.cos(thetas[0])) >= abs(np.sin(thetas[0])) else np.pi / 2
    snapped = [top, np.pi / 2 - top]  # perpendicular, as the principal directions are, even at 45 degrees
    off = abs(np.sin(thetas[0] - top))  # the sine of the directions' angle from the axes (both faces alike)
    if off < 0.05:
        families = [snapped]  # the quadric's directions are the axes: its chords are the snapped ones
    elif off <= np.sin(np.radians(SNAP_DEGREES)):
        families = [snapped, thetas]
    else:
        families = [thetas, snapped]
    out = []
    for angles in families:
        for pair in pairs:
            genome = np.zeros((2, k, 4), np.int64)
            for face, (theta, count) in enumerate(zip(angles, pair)):
                u, normal = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
                for slot in range(k):
                    if slot >= count:
                        genome[face, slot] = inert
                        continue
                    place = (slot + 1) * n / (count + 1)
                    if angles is snapped:  # a row or a column at the voxel the hand's spacing gives
                        r, end = int(place), n - 1
                        genome[face, slot] = (0, r, end, r) if theta == 0.0 else (r, 0, r, end)
                    else:
                        p = (n - 1) / 2 + (place - n / 2) * normal
                        genome[face, slot] = extend_to_rim(np.concatenate([p - u, p + u]), n)
            out.append(genome)
    return out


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
    elif move == "merge":  # on this face, and half the time on the other too: the faces' fibers co-adapt
        for side in (face, 1 - face) if rng.random() < 0.5 else (face,):
            merge_nearest(child[side], f if side == face else None, n)
    elif move == "cross":  # each fiber slot from either design
        take = rng.random((2, k)) < 0.5
        child[take] = mate[take]
    else:
        raise ValueError(f"unknown move {move!r}")
    return child


def paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Fiber ``b`` with its ends in the order that pairs them nearer to ``a``'s (the same line either way)."""
    flipped = b[[2, 3, 0, 1]]
    return flipped if np.abs(a - b).sum() > np.abs(a - flipped).sum() else b


def fiber_gap(a: np.ndarray, b: np.ndarray) -> int:
    """How far apart two fibers' endpoints are, in voxels (L1), with the ends paired the nearer way."""
    return int(np.abs(a - paired(a, b)).sum())


def merge_nearest(fibers: np.ndarray, slot: int | None, n: int):
    """In place on one face's ``fibers`` (k, 4): the fiber in ``slot`` (or, when None, whichever two lie
    nearest) and the face's fiber nearest it become one (``merged``) in its slot, the other off the disc."""
    inert = inert_fiber(n)
    on = [f for f in range(len(fibers)) if fiber_mask(fibers[f], n).any()]
    if inert is None or len(on) < 2:
        return
    if slot is None:
        _, a, b = min((fiber_gap(fibers[a], fibers[b]), a, b) for a in on for b in on if a < b)
    elif slot not in on:
        return
    else:
        a = slot
        b = min((g for g in on if g != a), key=lambda g: fiber_gap(fibers[a], fibers[g]))
    fibers[a] = merged(fibers[a], fibers[b], n)
    fibers[b] = inert


def merged(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """One fiber in place of two: along their length-weighted mean direction, through their length-weighted
    mean midpoint, spanning both (the line two parallel fibers straddle, as long as the longer reaches)."""
    b = paired(a, b)  # so that the two directions agree
    da, db = (a[2:] - a[:2]).astype(float), (b[2:] - b[:2]).astype(float)
    la, lb = np.hypot(*da) + 1.0, np.hypot(*db) + 1.0  # a one-voxel fiber still counts
    u = la * da + lb * db
    if not u.any():
        u = np.array([1.0, 0.0])
    u /= np.hypot(*u)
    centre = (la * (a[:2] + a[2:]) + lb * (b[:2] + b[2:])) / (2 * (la + lb))
    t = [float(u @ (p - centre)) for p in (a[:2], a[2:], b[:2], b[2:])]
    ends = np.concatenate([centre + min(t) * u, centre + max(t) * u])
    return np.clip(np.rint(ends), 0, n - 1).astype(np.int64)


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


def face_order(fibers: np.ndarray, n: int) -> float:
    """How parallel one face's fibers (k, 4) on the disc lie: the length-weighted nematic order
    |sum l exp(2i theta)| / sum l over them (1 for parallel chords, about 0.4 for five of the paper's random
    fibers; 0 for a face with none)."""
    total, weight = 0j, 0.0
    for fiber in fibers:
        if not fiber_mask(fiber, n).any():
            continue
        d = (fiber[2:] - fiber[:2]).astype(float)
        length = float(np.hypot(*d)) + 1.0  # a one-voxel fiber still counts
        total += length * np.exp(2j * np.arctan2(d[1], d[0]))
        weight += length
    return abs(total) / weight if weight else 0.0


def face_moves(genome: np.ndarray, n: int, order: float = 0.0) -> np.ndarray:
    """Every whole-face move of ``genome`` (2, k, 4): the fibers of one face that lie on the disc all moved
    by one voxel in one of 8 directions, or spread apart and drawn together, each moved one voxel per place
    from a middle fiber, across the face's mean direction (evenly spaced parallel chords stay evenly spaced,
    a voxel wider or narrower); (M, 2, k, 4), clipped to the grid, none the same as ``genome``. A face
    whose fibers make up for each other's misses can be uphill to change a fiber at a time and downhill to
    change at once. ``order``: only faces whose ``face_order`` is at least this move (0: every face)."""
    steps = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b]
    out = []
    for face in range(2):
        on = np.array([s for s in range(genome.shape[1]) if fiber_mask(genome[face, s], n).any()], np.int64)
        if not len(on) or (order > 0 and face_order(genome[face], n) < order):
            continue
        for a, b in steps:
            child = genome.copy()
            child[face, on] = np.clip(child[face, on] + [a, b, a, b], 0, n - 1)
            out.append(child)
        if len(on) < 2:
            continue
        fibers = genome[face, on].astype(float)
        d = fibers[:, 2:] - fibers[:, :2]
        d *= np.where(d @ d[np.argmax(np.abs(d).sum(1))] < 0, -1.0, 1.0)[:, None]  # one way round
        u = d.sum(axis=0)
        if not np.linalg.norm(u) > 0:
            continue
        normal = np.array([-u[1], u[0]]) / np.linalg.norm(u)
        # Places counted from a middle fiber, so that spacings change by one voxel each, whatever the count.
        place = np.argsort(np.argsort((fibers[:, :2] + fibers[:, 2:]) @ normal, kind="stable"), kind="stable")
        place = place - (len(on) - 1) // 2
        for sign in (1, -1):
            step = np.rint(sign * place[:, None] * normal[None]).astype(np.int64)
            child = genome.copy()
            child[face, on] = np.clip(child[face, on] + np.concatenate([step, step], axis=1), 0, n - 1)
            out.append(child)
    out = [child for child in out if np.any(child != genome)]  # a move the grid's edge clipped away
    return np.stack(out) if out else np.zeros((0, *genome.shape), np.int64)


def changed_slot(child: np.ndarray, parent: np.ndarray) -> tuple[int, int] | None:
    """(face, slot) of the one fiber in which ``child`` differs from ``parent`` (2, k, 4), or None."""
    differ = np.argwhere(np.any(child != parent, axis=-1))
    return (int(differ[0, 0]), int(differ[0, 1])) if len(differ) == 1 else None
