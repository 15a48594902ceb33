"""A memetic search built for the batched simulator: every generation is one large batch of new sheets.

Each trial keeps a small pool of the best distinct designs. A generation draws ``population`` children from
the pool; each child is its parent changed by one to three moves, the moves picked in proportion to how
often they have recently improved on a parent (adaptive operator selection). The moves (``optim.moves``) use
the problem's structure: they snap a fiber onto a row or a column, extend it to the rim, nudge or drop it,
move it to the other face, recombine two pool designs, and three more are steered by the curvature the
target still lacks (``curvature_need``: where a fiber is missing, on which face and along which direction,
or which fiber works against it); the guide also decides which fiber the other moves change. A ``polish``
share of every generation tries the best design's untried one-voxel neighbours; with ``shift`` set, up to
that share of the polish goes first to its untried whole-face moves (a face's fibers moved together by a
voxel, or spread or drawn together). Every simulated child that differs from the best in one fiber is kept
as the exact change it made to the heights; such changes to fibers apart often add up to within about a
tenth (fibers side by side interact more), so a ``combine``
share of each generation is the best design with the sets of two to four kept changes whose summed effect is
predicted closest to the target (a change that alone makes things worse often completes another, which no
single move finds), and a ``relay`` share is the best design with one face laid again, as a lattice or as
another pool design's face (a face that makes up for the other face's misses is a basin that no change of a
few fibers leaves). The pool holds one design per niche: a design that shares most of its fiber voxels with
a better one is left out, so the moves work on several basins at once while the polish and the combinations
work on the best. The pool, the polish and the moves' successes rank sheets by the geometric mean of the
height error and a curvature error (``evaluate.curvature_errors``, weight ``curvature``): a design that has
some of the true fibers right bends the sheet rightly where they lie, which the height error, summing every
fiber's miss over the whole disc, rewards less; the design reported is the one of least height error. When a
trial's best has not improved for ``patience`` generations the pool restarts from fresh designs (the best so
far is kept apart and reported), led by the next of the caller's ``later`` designs where it gave them (more of
a mask net's decodes: a restart from random designs does not come back near a start that was close to the
answer); fresh designs come from four priors (evenly spaced parallel chords along
the principal directions of the target's best-fit quadric, a ``lattice`` share of them; the paper's uniform
draw, rows and columns, and the guide on the flat sheet).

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
from sim.metrics import simulation_error

from .evaluate import Evaluator
from .ga import SearchConfig, kept_best, record_history, trial_rngs
from .moves import (
    MOVES,
    Guide,
    Quadric,
    apply_move,
    changed_slot,
    curvature_need,
    even_lattices,
    face_moves,
    guided_design,
    inert_fiber,
    lattice_design,
    neighbours,
    prior_design,
    target_quadric,
)
from .plate import Blend, PlateModel
from .surrogate import ShapeModel, bond_features, disc_heights, fiber_features, full_tops
from .swaps import (
    SWAP_FIBERS,
    Changes,
    combined_children,
    designed,
    fiber_effects,
    flattener,
    output_voxels,
    swap_catalog,
    swap_children,
)

# Recent successes fade by this factor a generation, so the move weights follow the search's stage.
DECAY = 0.8
FLOOR = 0.02  # no move's probability falls below this share
# Screening: the surrogate learns from each trial's latest MEMORY sheets; EXPLORE of each generation is drawn
# from the candidates it ranks low, so its blind spots still get simulated.
MEMORY = 384
# A state's ``pending`` while the proposed generation's bookkeeping is in the worker processes.
IN_WORKERS = "in workers"
EXPLORE = 0.25
# Candidate kinds: drawn by the moves, swaps chosen by the surrogate, combinations of simulated changes, and the
# designs handed in to start from, which the first generation simulates whatever the screen says.
MOVED, SWAPPED, COMBINED, GIVEN = 0, 1, 2, 3
SURROGATES = ("plate", "learned", "blend")
PATIENCE_ON = ("trial", "restart")  # whose best must improve: the trial's so far, or that since the last restart


@dataclass(frozen=True, kw_only=True)
class MemeticConfig(SearchConfig):
    """population: new sheets per generation per trial; generations: the initial one included; elites: the
    pool's size; patience: generations without a new best before the pool restarts; patience_on: whose best
    counts, "trial" (the best so far, so a restart that does not soon beat it restarts again) or "restart"
    (the best since the pool last started, so every start gets the whole patience); polish: the share of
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
    restarts); lattice: the share of the fresh designs (the first generation's, and those of a restart) that
    are evenly spaced parallel chords on each face, along the directions the target's curvature asks of
    each face (``moves.lattice_design``; the rest are drawn as the paper draws them, from the row/column
    prior and along the target's curvature, a third each); relay: the share of the candidates that are the
    best design with one face laid again, as a lattice or as another pool design's face (``_relay``), so
    that a face which only makes up for the other face's misses can be replaced whole; shift: the share of
    the polish that goes first to the best design's untried whole-face moves (``moves.face_moves``: a
    face's fibers moved together by a voxel, or spread or drawn together), the rest to its one-voxel
    neighbours (0, the default: none; measured on small sheets, mixed, so not on by default); shift_order:
    only faces whose fibers lie at least this parallel move whole (``moves.face_order``; 0: every face);
    even: the share of the first generation that goes to the textbook layouts of the target's quadric,
    evenly spaced full chords at the hand's spacing for each count pair, in ``moves.even_lattices``' order
    (none when the quadric explains under 95 % of the target, ``moves.EVEN_FIT``; 0: none). The design
    reported is always the one with the least error."""

    population: int = 48
    generations: int = 50
    elites: int | None = None  # default: 6, or the population if it is smaller
    patience: int = 12
    patience_on: str = "trial"
    polish: float = 0.25
    screen: int = 4
    swap: float = 0.5
    combine: float = 0.125
    niche: float = 0.5
    curvature: float = 0.5
    surrogate: str = "blend"
    designs: int = 4
    lattice: float = 0.25
    relay: float = 0.0625
    shift: float = 0.0
    shift_order: float = 0.0
    even: float = 0.25

    def __post_init__(self):
        super().__post_init__()
        if self.elites is None:
            object.__setattr__(self, "elites", min(6, self.population))
        if not isinstance(self.elites, int) or not 1 <= self.elites <= self.population:
            raise ValueError(f"elites must be an integer in 1..population ({self.population}), got {self.elites!r}")
        if not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"patience must be a positive integer, got {self.patience!r}")
        if self.patience_on not in PATIENCE_ON:
            raise ValueError(f"patience_on must be one of {', '.join(PATIENCE_ON)}, got {self.patience_on!r}")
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
        if not (isinstance(self.lattice, (int, float)) and 0 <= self.lattice <= 1):
            raise ValueError(f"lattice must be a share of the fresh designs in [0, 1] (0: none), got {self.lattice!r}")
        if self.surrogate not in SURROGATES:
            raise ValueError(f"surrogate must be one of {', '.join(SURROGATES)}, got {self.surrogate!r}")
        if not 0 <= self.combine <= 1 - self.polish - self.swap:
            raise ValueError(f"combine must be a fraction in [0, 1 - polish - swap] ({1 - self.polish - self.swap:g}), "
                             f"got {self.combine!r} (polish, swap and combine are shares of one generation)")
        if not (isinstance(self.shift, (int, float)) and 0 <= self.shift <= 1):
            raise ValueError(f"shift must be a share of the polish in [0, 1] (0: none), got {self.shift!r}")
        if not (isinstance(self.even, (int, float)) and 0 <= self.even <= 1):
            raise ValueError(f"even must be a share of the first generation in [0, 1] (0: none), got {self.even!r}")
        if not (isinstance(self.shift_order, (int, float)) and 0 <= self.shift_order <= 1):
            raise ValueError(f"shift_order must be a face's nematic order in [0, 1] (0: every face moves), "
                             f"got {self.shift_order!r}")
        left = 1 - self.polish - self.swap - self.combine
        if not (isinstance(self.relay, (int, float)) and 0 <= self.relay <= left + 1e-12):
            raise ValueError(f"relay must be a fraction in [0, 1 - polish - swap - combine] ({left:g}), got "
                             f"{self.relay!r} (polish, swap, combine and relay are shares of one generation)")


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
    pending: list | str | None = None  # per trial (kids, parents, moves, features) of a proposal, or IN_WORKERS
    data: list | None = None  # per trial: the surrogate's (features float16 (m, p), disc heights float32 (m, q))
    changes: list | None = None  # per trial: the best design's simulated one-fiber ``Changes``, or None
    restarts: np.ndarray | None = None  # per trial: how often its pool started afresh (None: a run before them)
    start_best: np.ndarray | None = None  # per trial: the least error since the pool last started


class Memetic:
    name = "memetic"

    def __init__(self, config: MemeticConfig, initial: np.ndarray | None = None, workers: int | None = None,
                 known: tuple[np.ndarray, np.ndarray] | None = None, later: np.ndarray | None = None):
        """initial: designs (j, 2, k, 4) that every trial's first generation simulates before its fresh ones,
        for example a learned policy's design to refine; j must not exceed the population. later: designs
        (r, j, 2, k, 4), the i-th of which a trial's i-th restart simulates first (restarts past r draw fresh
        designs alone). known: designs
        (j, 2, k, 4) and their settled tops (j, n, n), metres, simulated before on the same sheet (a library's):
        every trial starts with them in its pool, its memo and its surrogate's data, and they cost no sheets,
        so the first generation already screens and moves from them. workers: processes
        that run the trials' host work side by side (``optim.trials``; 1: none, in this process; None: one a
        trial on a GPU, none on the CPU). The results do not depend on it."""
        if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
            raise ValueError(f"workers must be a positive integer (1: none) or None (automatic), got {workers!r}")
        self.config = config
        self.workers = workers
        self._pool = None
        self.initial = self.later = None
        if initial is not None or later is not None:
            self.set_initial(initial, later)
        self.known = None
        if known is not None:
            genomes, tops = np.asarray(known[0], dtype=np.int64), np.asarray(known[1], dtype=np.float64)
            k = config.fibers_per_face
            if genomes.ndim != 4 or genomes.shape[1:] != (2, k, 4) or tops.ndim != 3 or len(tops) != len(genomes):
                raise ValueError(f"known designs must be (j, 2, {k}, 4) with tops (j, n, n), got {genomes.shape} "
                                 f"and {tops.shape}")
            self.known = (genomes, tops)

    def set_initial(self, initial: np.ndarray | None, later: np.ndarray | None = None) -> None:
        """The designs (j, 2, k, 4) every trial's first generation simulates first, and those (r, j, 2, k, 4)
        of its restarts (as ``initial`` and ``later`` above); set before the first step, for starts that
        depend on the target (``evolve --masks``)."""
        k, population = self.config.fibers_per_face, self.config.population
        if initial is not None:
            initial = np.asarray(initial, dtype=np.int64)
            if initial.ndim == 3:
                initial = initial[None]
            if initial.ndim != 4 or initial.shape[1:] != (2, k, 4):
                raise ValueError(f"initial designs must have shape (j, 2, {k}, 4), got {initial.shape}")
            if len(initial) > population:
                raise ValueError(f"{len(initial)} initial designs do not fit a generation of {population}")
        if later is not None:
            later = np.asarray(later, dtype=np.int64)
            if later.ndim != 5 or later.shape[2:] != (2, k, 4):
                raise ValueError(f"the restarts' designs must have shape (r, j, 2, {k}, 4), got {later.shape}")
            if later.shape[1] > population:
                raise ValueError(f"{later.shape[1]} designs a restart do not fit a generation of {population}")
            if not len(later) or not later.shape[1]:
                later = None
        self.initial, self.later = initial, later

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

    def _fresh(self, rng, flat: Guide, n, quadric: Quadric):
        """A design from no parent: ``lattice`` of them evenly spaced parallel chords, the rest a third each
        drawn as the paper's GA draws them (endpoints uniform), from the row/column prior, and laid along the
        target's own curvature. Weak stepped fibers suit shallow targets, straight ones deep ones; selection
        keeps what fits."""
        k, u, lattice = self.config.fibers_per_face, rng.random(), self.config.lattice
        if u < lattice:
            return lattice_design(rng, quadric, k, n)
        u = (u - lattice) / (1 - lattice)  # the same draw as without lattices when lattice is 0
        if u < 1 / 3:
            return rng.integers(0, n, size=(2, k, 4))
        return prior_design(rng, k, n) if u < 2 / 3 else guided_design(rng, flat, k, n)

    def _relay(self, rng, pool, best, quadric: Quadric, n):
        """The best design with one face laid again, half the time as evenly spaced parallel chords
        (``lattice_design``) and half the time as another pool design's face. A face whose fibers make up for
        the other face's misses holds the search in a basin that no change of one or a few fibers leaves: on
        the saddle a design at 0.85 % has the hand design's rows on top, and every step of the way to its
        columns below is uphill until the last."""
        child = pool[best].copy()
        face = int(rng.integers(0, 2))
        others = [i for i in range(len(pool)) if i != best]
        if others and rng.random() < 0.5:
            child[face] = pool[others[int(rng.integers(0, len(others)))]][face]
        else:
            child[face] = lattice_design(rng, quadric, self.config.fibers_per_face, n)[face]
        return child

    def _children(self, t, state, evaluator, count, model=None):
        """count new designs for trial t and, for each, its parent (-1: fresh) and the moves used; ``model``,
        the trial's surrogate, proposes the swaps."""
        c, rng, memo = self.config, state.rngs[t], state.memo[t]
        n, voxel = evaluator.spec.diameter_voxels, evaluator.spec.voxel_size_m
        flat = curvature_need(evaluator.target, None, voxel)
        quadric = target_quadric(evaluator.target)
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
                take(child, -1, [], kind=GIVEN)
        elif not len(pool) and self.later is not None and state.restarts is not None:
            restart = int(state.restarts[t])
            for child in self.later[restart - 1] if 1 <= restart <= len(self.later) else ():
                take(child, -1, [], kind=GIVEN)
        if state.generation < 0 and c.even > 0:
            evens = len(kids) + min(int(c.even * count), count - len(kids))
            for child in even_lattices(quadric, c.fibers_per_face, n):
                if len(kids) >= evens:
                    break
                take(child, -1, [])
        if len(pool):
            best = int(order[0])
            if c.combine > 0:
                self._combine(t, state, evaluator, best, int(c.combine * c.population), take)
            # The best's untried face moves (with ``shift``) and then its untried one-voxel neighbours, in a
            # random order, fill the polish share.
            polish = len(kids) + int(c.polish * count)
            shifts = len(kids) + int(c.shift * c.polish * count)
            for child in face_moves(pool[best], n, c.shift_order) if c.shift > 0 else ():
                if len(kids) >= shifts:
                    break
                take(child, best, [])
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
            relays = len(kids) + int(c.relay * count)
            for _ in range(4 * (relays - len(kids))):
                if len(kids) >= relays:
                    break
                take(self._relay(rng, pool, best, quadric, n), best, [])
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
                    child, parent, used = self._fresh(rng, flat, n, quadric), -1, []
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
                take(self._fresh(rng, flat, n, quadric), -1, [])
        # The shares above fit a generation, except the first one's after known designs filled the pool: its
        # given designs and layouts come first, and what overflows is the last of the pool's moves.
        del kids[count:], parents[count:], moves[count:], kinds[count:]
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
        for given in (self.initial, self.later):
            if given is not None and np.any((given < 0) | (given >= n)):
                raise ValueError(f"an initial design has an endpoint off the {n}-voxel grid")
        empty = [np.zeros((0, 2, k, 4), np.int64) for _ in range(T)]
        state = MemeticState(-1, empty, [np.zeros(0) for _ in range(T)], [np.zeros((0, n, n)) for _ in range(T)],
                             np.zeros((T, 2, k, 4), np.int64), np.full(T, np.inf), np.zeros((T, n, n)),
                             np.zeros((T, m)), np.zeros((T, m)), np.zeros(T, np.int64),
                             trial_rngs(c.seed, T, c.first_trial), [],
                             [{} for _ in range(T)], 0, restarts=np.zeros(T, np.int64),
                             start_best=np.full(T, np.inf))
        if self.known is not None:
            self._take_known(state, evaluator)
        return state

    def _take_known(self, state: MemeticState, evaluator: Evaluator):
        """Every trial's pool, memo, best and surrogate data from the known designs, as if a generation had
        simulated them, without counting a sheet or a generation."""
        c, n = self.config, evaluator.spec.diameter_voxels
        genomes, tops = self.known
        if tops.shape[1:] != (n, n) or np.any((genomes < 0) | (genomes >= n)):
            raise ValueError(f"the known designs are not of the {n}-voxel sheet")
        tops = np.nan_to_num(tops)  # a library keeps NaN off the disc, where no error or feature reads
        scores = evaluator.score(tops, np.ones(len(tops), bool), np.zeros(len(tops), bool))
        ranks = self._ranks(scores.errors, scores.curvature() if c.curvature > 0 else None)
        keys = [design_key(g, n) for g in genomes]
        features = bond_features(genomes, n) if c.screen > 1 else None
        state.data = [None] * c.trials
        for t in range(c.trials):
            self._remember(state, t, keys, scores.errors, features, tops)
            self._select(state, t, genomes, keys, ranks, scores.errors, tops)

    def _remember(self, state: MemeticState, t: int, keys, errors, features, tops):
        """Trial t's memo of simulated designs and, when it screens, its surrogate's latest MEMORY sheets."""
        if self.config.screen > 1:
            ok = np.isfinite(errors)
            x, y = features[ok].astype(np.float16), disc_heights(tops[ok])
            if state.data[t] is not None:
                x, y = np.concatenate([state.data[t][0], x]), np.concatenate([state.data[t][1], y])
            state.data[t] = (x[-MEMORY:], y[-MEMORY:])
        for key, err in zip(keys, errors):
            state.memo[t][key] = float(err)

    def step(self, state: MemeticState, evaluator: Evaluator) -> MemeticState:
        kids = self.propose(state, evaluator)
        return self.absorb(state, evaluator(kids), evaluator.spec.diameter_voxels)

    def __getstate__(self):
        return {**self.__dict__, "_pool": None}  # worker processes stay with the process that started them

    def close(self):
        """Stop the worker processes, if any (a later generation starts them again)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def _workers(self, evaluator: Evaluator):
        from .trials import TrialWorkers, auto_workers

        count = self.workers if self.workers is not None else auto_workers(self.config.trials, evaluator.device)
        if min(count, self.config.trials) < 2:
            return None
        if self._pool is None:
            self._pool = TrialWorkers(self.config, (self.initial, self.later), evaluator, count)
        return self._pool

    def propose(self, state: MemeticState, evaluator: Evaluator) -> np.ndarray:
        """The next generation's designs, (trials * population, 2, k, 4); ``absorb`` takes their scores.
        The split lets one simulator batch serve several searches (several targets, in a study)."""
        c, n = self.config, evaluator.spec.diameter_voxels
        pool = self._workers(evaluator)
        if pool is not None:
            state.pending = IN_WORKERS
            return np.concatenate(pool.propose(state))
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
        so better predicted than the surrogate could) and every given design; the swap share of the generation
        from the swap candidates, by the surrogate; the rest from the other candidates, the surrogate's best and
        EXPLORE of them drawn from the others. The swaps were chosen by the same model, so their predictions are
        biased low: ranked among the others they would crowd out the one-voxel fixes near a good design."""
        c, n = self.config, evaluator.spec.diameter_voxels
        heights = self._predicted(model, features, kids, n)
        parents = np.array(parents)
        have = parents >= 0
        if have.any():
            # A child is its parent's simulated shape plus the model's change between the two.
            offset = disc_heights(state.pool_tops[t]) - self._predicted(model, None, state.pool[t], n)
            heights[have] += offset[parents[have]]
        errors = simulation_error(full_tops(heights, n), evaluator.target, align=evaluator.align)
        order = np.argsort(errors, kind="stable")
        always = np.isin(kinds, (COMBINED, GIVEN))
        combined = np.flatnonzero(always)
        order = order[~always[order]]
        swaps = kinds[order] == SWAPPED
        ranked = order[swaps]
        # The given designs and combinations come first; the swaps' share is what they leave of it.
        combined = combined[:c.population]
        swap = max(0, min(int(round(c.swap * c.population)), c.population - len(combined)))
        own = np.concatenate([combined, ranked[:swap]]).astype(int)
        order = np.concatenate([order[~swaps], ranked[len(own) - len(combined):]])  # leftover swaps last
        count = c.population - len(own)
        trusted = int(round((1 - EXPLORE) * count))
        rest = state.rngs[t].choice(order[trusted:], size=count - trusted, replace=False)
        return np.sort(np.concatenate([own, order[:trusted], rest]))

    def _predicted(self, model, features, designs, n: int) -> np.ndarray:
        """The surrogate's disc heights (M, q) of designs (M, 2, k, 4), from their ``bond_features`` (None: made
        here); a study may screen by another model here."""
        return model.predict(bond_features(designs, n) if features is None else features)

    def absorb(self, state: MemeticState, scores, n: int) -> MemeticState:
        c = self.config
        made, state.pending = state.pending, None
        if made == IN_WORKERS:  # the trials' own work is done in the worker processes
            self._pool.absorb(state, [scores.part(t * c.population, (t + 1) * c.population) for t in range(c.trials)])
            return self._finish(state, scores)
        if getattr(state, "changes", None) is None:  # a state from before combining had none
            state.changes = [None] * c.trials
        state.successes *= DECAY
        state.uses *= DECAY
        curvature = scores.curvature() if c.curvature > 0 else None
        for t, (kids, parents, moves, features) in enumerate(made):
            part = slice(t * c.population, (t + 1) * c.population)
            errors, tops = scores.errors[part], scores.tops[part]
            ranks = self._ranks(errors, None if curvature is None else curvature[part])
            keys = [design_key(kid, n) for kid in kids]
            self._remember(state, t, keys, errors, features, tops)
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
        return self._finish(state, scores)

    def _finish(self, state: MemeticState, scores) -> MemeticState:
        """The run's part of absorbing a generation, once every trial has taken its own."""
        c = self.config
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
        improved = errors[best] < state.best_errors[t]
        if improved:
            state.best_errors[t], state.best_genomes[t], state.best_tops[t] = errors[best], kids[best], tops[best]
        if state.start_best is not None:
            if errors[best] < state.start_best[t]:
                state.start_best[t] = errors[best]
                improved |= self.config.patience_on == "restart"
        state.stall[t] = 0 if improved else state.stall[t] + 1
        if state.stall[t] >= self.config.patience:
            # Start the pool afresh: the next generation is all fresh designs; the best stays in best_*.
            keep = keep[:0]
            state.stall[t] = 0
            if state.restarts is not None:
                state.restarts[t] += 1
            if state.start_best is not None:
                state.start_best[t] = np.inf
            state.successes[t] = 0
            state.uses[t] = 0
        state.pool[t], state.pool_errors[t], state.pool_tops[t] = genomes[keep], errs[keep], tps[keep]

    def best(self, state: MemeticState) -> list[dict]:
        return kept_best(state)
