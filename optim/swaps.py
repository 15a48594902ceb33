"""Proposals built on linear predictions of the settled heights: swaps of catalog fibers chosen by a surrogate,
combinations of a design's simulated one-fiber changes, and whole designs laid fiber by fiber from no fibers.

All of them score a candidate by the L1 miss of its predicted heights at a design's ``output_voxels``, with
what the error ignores removed (``flattener``), so that they rank thousands of candidates for the cost of a
few matrix products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane

from .evaluate import Evaluator
from .moves import axis_fiber, changed_slot, inert_fiber
from .surrogate import ShapeModel, fiber_features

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

    k = genome.shape[1]
    work = np.empty(gain.shape[1:], np.float32)  # (C, q'): one slot's misses at a time, reused

    def scores(r):
        """(2, k, C): the predicted L1 miss of each (face, slot, catalog fiber) replacement from residual r."""
        base = r[None, None, :] - lose  # (2, k, q')
        out = np.empty((2, k, gain.shape[1]), np.float32)
        # A slot at a time, in place: the whole (2, k, C, q') block would not stay in cache (same sums, bit for bit).
        for f in range(2):
            for s in range(k):
                np.add(gain[f], base[f, s], out=work)
                np.abs(work, out=work)
                work.sum(axis=-1, out=out[f, s])
        return out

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
