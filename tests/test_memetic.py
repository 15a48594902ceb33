"""The memetic search: its moves, the guide, determinism, the exact budget, and finding a known design."""

import numpy as np
import pytest

from optim import surrogate
from optim.evaluate import Evaluator, curvature_errors, genome_to_pattern
from optim.memetic import Memetic, MemeticConfig, design_key, distinct
from optim.moves import (
    MOVES,
    apply_move,
    curvature_need,
    even_lattices,
    extend_to_rim,
    face_moves,
    face_order,
    lattice_design,
    merge_nearest,
    merged,
    neighbours,
    target_quadric,
)
from optim.surrogate import ShapeModel, bond_features, fiber_features
from optim.swaps import (
    COMBINE_DEPTH,
    SWAP_DEPTH,
    SWAP_GREEDY,
    Changes,
    combined_children,
    designed,
    fiber_effects,
    swap_catalog,
    swap_children,
)
from sim import SheetSpec, simulate
from sim.fibers import FiberPattern, fiber_mask
from sim.metrics import simulation_error
from sim.targets import from_function

TINY = SheetSpec(diameter_voxels=15)


@pytest.fixture(scope="module")
def axis_target():
    """The shape of a simulated axis-aligned design, so a design with 0 % error exists."""
    design = FiberPattern(top=((0, 4, 14, 4), (0, 10, 14, 10)), bottom=((7, 0, 7, 14),))
    return simulate(design, spec=TINY).top[0]



def run(target, budget, seed=0, trials=1, **settings):
    evaluator = Evaluator(target, TINY)
    method = Memetic(MemeticConfig(fibers_per_face=3, trials=trials, seed=seed, generations=10**6, **settings))
    state = method.start(evaluator)
    while state.evaluations + trials * method.new_per_generation <= budget * trials:
        state = method.step(state, evaluator)
    return method, state, evaluator


def test_design_key_sees_only_the_voxels_under_fibers():
    n = 25
    a = np.array([[[0, 12, 24, 12]], [[12, 3, 12, 20]]])
    flipped = np.array([[[24, 12, 0, 12]], [[12, 20, 12, 3]]])  # the same fibers drawn the other way
    corner = np.array([[[0, 12, 24, 12]], [[0, 0, 0, 0]]])  # the bottom fiber moved off the disc
    off = np.array([[[0, 12, 24, 12]], [[0, 1, 1, 0]]])  # another fiber wholly off the disc
    assert design_key(a, n) == design_key(flipped, n)
    assert design_key(corner, n) == design_key(off, n) != design_key(a, n)
    # Swapping the faces is another sheet.
    assert design_key(a[::-1], n) != design_key(a, n)


def test_moves_stay_on_the_grid_and_change_the_design():
    rng = np.random.default_rng(1)
    n, k = 25, 4
    genome = rng.integers(0, n, size=(2, k, 4))
    target = simulate(genome_to_pattern(genome), spec=SheetSpec(diameter_voxels=n)).top[0]
    guide = curvature_need(target, None, 0.0028)
    mate = rng.integers(0, n, size=(2, k, 4))
    changed = {m: 0 for m in MOVES}
    for _ in range(40):
        for move in MOVES:
            child = apply_move(move, rng, genome, n, mate, guide)
            assert child.shape == genome.shape and child.min() >= 0 and child.max() < n
            changed[move] += int(not np.array_equal(child, genome))
    assert all(count > 0 for count in changed.values()), changed
    with pytest.raises(ValueError, match="unknown move"):
        apply_move("teleport", rng, genome, n, mate, guide)


def test_extend_reaches_the_grid_edge_along_the_fiber():
    assert extend_to_rim(np.array([5, 7, 10, 7]), 25).tolist() == [0, 7, 24, 7]
    assert extend_to_rim(np.array([3, 3, 5, 5]), 25).tolist() == [0, 0, 24, 24]
    assert extend_to_rim(np.array([6, 6, 6, 6]), 25).tolist() == [6, 6, 6, 6]


def test_merge_makes_the_line_two_parallel_fibers_straddle():
    # A long fiber a voxel below the line and a shorter one two above it, either end first: the full line.
    assert merged(np.array([3, 9, 12, 9]), np.array([0, 6, 14, 6]), 15).tolist() == [0, 7, 14, 7]
    assert merged(np.array([12, 9, 3, 9]), np.array([0, 6, 14, 6]), 15).tolist() == [14, 7, 0, 7]
    assert merged(np.array([0, 0, 10, 10]), np.array([1, 0, 11, 10]), 15).tolist() == [0, 0, 11, 10]
    # The merge takes the face's nearest fiber into the chosen one's slot and drops the other off the disc.
    face = np.array([[0, 6, 14, 6], [2, 2, 2, 12], [3, 9, 12, 9]])
    merge_nearest(face, 0, 15)
    assert face.tolist() == [[0, 7, 14, 7], [2, 2, 2, 12], [0, 0, 0, 0]]
    alone = np.array([[0, 6, 14, 6], [0, 0, 0, 0]])
    merge_nearest(alone, None, 15)  # one fiber on the disc: nothing to merge
    assert alone.tolist() == [[0, 6, 14, 6], [0, 0, 0, 0]]


def test_neighbours_are_every_one_voxel_change_of_one_fiber():
    genome = np.array([[[5, 5, 10, 5]], [[7, 2, 7, 12]]])
    near = neighbours(genome, 25)
    assert near.shape == (2 * 3 * 8, 2, 1, 4)
    diff = np.abs(near - genome).reshape(len(near), -1)
    assert diff.max() == 1 and (diff.sum(axis=1) > 0).all()
    # Each changes one fiber only.
    assert all((np.abs(c - genome).sum(axis=-1) > 0).sum() == 1 for c in near)


def test_face_moves_move_a_face_whole_and_keep_a_lattice_even():
    """Three rows over two columns: each face moved a voxel in 8 ways, and spread or drawn together a voxel
    a place from a middle one (rows 6, 12, 18 become 5, 12, 19 and 7, 12, 17); a fiber off the disc stays."""
    n = 25
    genome = np.zeros((2, 4, 4), np.int64)  # slot 3 on each face, and slot 2 below: the corner, off the disc
    genome[0, :3] = [[0, 6, 24, 6], [24, 12, 0, 12], [0, 18, 24, 18]]
    genome[1, :2] = [[9, 0, 9, 24], [15, 24, 15, 0]]
    moves = face_moves(genome, n)
    assert moves.shape == (2 * (8 + 2), 2, 4, 4)
    for child in moves:
        changed = np.any(child != genome, axis=-1)
        assert changed.any(axis=1).sum() == 1  # one face
        face = int(np.flatnonzero(changed.any(axis=1))[0])
        np.testing.assert_array_equal(child[face, 3], genome[face, 3])
    rows = {tuple(sorted(int(f[1]) for f in child[0, :3])) for child in moves[:10]}
    assert {(5, 12, 19), (7, 12, 17), (5, 11, 17), (7, 13, 19)} <= rows
    columns = [tuple(sorted(int(f[0]) for f in child[1, :2])) for child in moves[10:]]
    assert {(8, 14), (9, 15), (10, 16)} == set(columns[:8])
    # Two columns spread and drawn together: one stays, the other moves a voxel (spacing 6 to 7 and 5).
    assert sorted(b - a for a, b in columns[8:]) == [5, 7] and all({9, 15} & set(c) for c in columns[8:])
    # Every fiber stays on the grid, and stays straight: a row is still a row.
    assert moves.min() >= 0 and moves.max() <= n - 1
    assert all(child[0, s, 1] == child[0, s, 3] for child in moves for s in range(3))
    # A face with one fiber only shifts; a face with none has no moves.
    one = genome.copy()
    one[1] = 0
    one[0, 1:] = 0
    assert face_moves(one, n).shape == (8, 2, 4, 4)
    assert face_moves(np.zeros((2, 2, 4), np.int64), n).shape == (0, 2, 2, 4)


def test_face_order_reads_how_parallel_a_face_lies_and_gates_the_face_moves():
    n = 25
    genome = np.zeros((2, 3, 4), np.int64)  # the corner (0, 0) lies off the disc
    genome[0] = [[0, 6, 24, 6], [24, 12, 0, 12], [2, 18, 22, 18]]  # parallel rows, either way round
    genome[1, :2] = [[0, 12, 24, 12], [12, 0, 12, 24]]  # a cross of two equal chords
    assert face_order(genome[0], n) == pytest.approx(1.0)
    assert face_order(genome[1], n) == pytest.approx(0.0, abs=1e-9)
    assert face_order(np.zeros((3, 4), np.int64), n) == 0.0
    diagonal = np.array([[4, 4, 20, 20], [6, 2, 22, 18]])  # two diagonals: as parallel as two rows
    assert face_order(diagonal, n) == pytest.approx(1.0)
    every = face_moves(genome, n)
    lattice = face_moves(genome, n, order=0.9)
    # Only the rows move under the gate, and they move as they do without it.
    assert len(lattice) == 10 and len(every) == 20
    assert all(np.array_equal(child[1], genome[1]) for child in lattice)
    np.testing.assert_array_equal(lattice, every[:10])


def test_a_shift_share_of_the_polish_tries_the_best_designs_face_moves():
    config = MemeticConfig(fibers_per_face=2, population=16, seed=0, shift=1.0, combine=0.0, relay=0.0)
    target = simulate(FiberPattern(top=((0, 7, 14, 7),), bottom=((7, 0, 7, 14),)), spec=TINY).top[0]
    evaluator = Evaluator(target, TINY)
    method = Memetic(config)
    state = method.start(evaluator)
    best = state.pool[0][int(np.argmin(state.pool_errors[0]))]
    moves = {design_key(g, TINY.diameter_voxels) for g in face_moves(best, TINY.diameter_voxels)}
    untried = moves - set(state.memo[0])
    kids = method._children(0, state, evaluator, 16)[0]
    got = [design_key(g, TINY.diameter_voxels) in untried for g in kids]
    # The polish's share (a quarter of 16) is all face moves, first; none are tried without the setting.
    assert len(untried) >= 4 and got[:4] == [True] * 4
    plain = Memetic(MemeticConfig(fibers_per_face=2, population=16, seed=0, combine=0.0, relay=0.0))
    kids = plain._children(0, state, evaluator, 16)[0]
    assert sum(design_key(g, TINY.diameter_voxels) in untried for g in kids) < 4


def test_the_guide_reads_face_and_direction_from_curvature():
    """A top fiber along x curls the sheet up along x: the flat sheet's guide asks for a top fiber along x
    there, and the sheet itself asks for nothing more."""
    n = 25
    spec = SheetSpec(diameter_voxels=n)
    shape = simulate(FiberPattern(top=((3, 12, 21, 12),)), spec=spec).top[0]
    guide = curvature_need(shape, None, spec.voxel_size_m)
    # On the fiber the larger need is the positive one (a top fiber), and it runs along x.
    assert guide.lam[0, 12, 12] > abs(guide.lam[1, 12, 12]) > 0
    assert abs(np.cos(guide.theta[0, 12, 12])) > 0.99
    np.testing.assert_allclose(guide.weight.sum(), 1.0)
    assert np.abs(curvature_need(shape, shape, spec.voxel_size_m).lam).max() == 0


def test_lattices_follow_the_target_quadric():
    """x^2 - y^2 asks for top chords along x and bottom ones along y, evenly spaced; x^2 for top chords only;
    a target no quadric explains (x^3 - 3 x y^2) for chords in any direction."""
    n = 25
    spec = SheetSpec(diameter_voxels=n)
    saddle_like = target_quadric(from_function(lambda x, y: 0.01 * (x ** 2 - y ** 2), spec))
    assert saddle_like.fit > 0.999
    rng = np.random.default_rng(0)
    for _ in range(20):
        genome = lattice_design(rng, saddle_like, 5, n)
        assert genome.min() >= 0 and genome.max() < n
        on = [[f for f in face if fiber_mask(f, n).any()] for face in genome]
        assert all(f[1] == f[3] and {f[0], f[2]} == {0, n - 1} for f in on[0])  # rows, rim to rim
        assert all(f[0] == f[2] and {f[1], f[3]} == {0, n - 1} for f in on[1])  # columns
        rows = sorted(f[1] for f in on[0])
        if len(rows) >= 3:  # evenly spaced, to the voxel
            assert np.ptp(np.diff(rows)) <= 1
    cylinder = target_quadric(from_function(lambda x, y: 0.01 * x ** 2, spec))
    assert not any(fiber_mask(f, n).any() for _ in range(20) for f in lattice_design(rng, cylinder, 5, n)[1])
    monkey = target_quadric(from_function(lambda x, y: 0.01 * (x ** 3 - 3 * x * y ** 2), spec))
    assert monkey.fit < 0.01
    angles = {round(float(np.arctan2(f[3] - f[1], f[2] - f[0])) % np.pi, 1) for _ in range(40)
              for f in lattice_design(rng, monkey, 5, n)[0] if fiber_mask(f, n).any()}
    assert len(angles) > 4


def test_a_relay_lays_one_face_of_the_best_again():
    """Half the relays take a face from another pool design, half lay it as a lattice along the target's
    curvature (rows on top and columns below for x^2 - y^2); the other face stays the best's."""
    n = 25
    quadric = target_quadric(from_function(lambda x, y: 0.01 * (x ** 2 - y ** 2), SheetSpec(diameter_voxels=n)))
    rng = np.random.default_rng(3)
    pool = rng.integers(0, n, size=(3, 2, 5, 4))
    method = Memetic(MemeticConfig(fibers_per_face=5, relay=0.0625))
    kinds = set()
    for _ in range(40):
        child = method._relay(rng, pool, 1, quadric, n)
        same = [np.array_equal(child[face], pool[1][face]) for face in range(2)]
        assert sum(same) == 1
        face = same.index(False)
        if any(np.array_equal(child[face], pool[other][face]) for other in (0, 2)):
            kinds.add("pool")
        else:
            on = [f for f in child[face] if fiber_mask(f, n).any()]
            straight = all(f[1 - face] == f[3 - face] for f in on)  # rows keep y, columns keep x
            kinds.add("lattice" if straight else "other")
    assert kinds <= {"pool", "lattice"} and len(kinds) == 2
    # A pool of one design has no other face to take: every relay is a lattice.
    for _ in range(10):
        child = method._relay(rng, pool[:1], 0, quadric, n)
        face = [np.array_equal(child[f], pool[0][f]) for f in range(2)].index(False)
        on = [f for f in child[face] if fiber_mask(f, n).any()]
        assert on and all(f[1 - face] == f[3 - face] for f in on)


@pytest.mark.parametrize("settings", [dict(screen=1), dict(screen=3, swap=0.0, polish=0.5), dict(screen=3)])
def test_same_seed_same_run_and_the_budget_is_exact(axis_target, settings):
    # Swaps (on unless screen is 1 or swap 0) start once the surrogate has two generations of data.
    budget = 48 if settings.get("screen") == 1 or settings.get("swap") == 0 else 72
    method, a, evaluator = run(axis_target, budget, seed=5, population=12, **settings)
    _, b, _ = run(axis_target, budget, seed=5, population=12, **settings)
    _, c, _ = run(axis_target, budget, seed=6, population=12, **settings)
    assert a.history == b.history and np.array_equal(a.best_genomes, b.best_genomes)
    assert a.history != c.history
    # Every generation simulates exactly `population` new sheets, none twice.
    assert a.evaluations == evaluator.evaluations == budget
    assert len(a.memo[0]) == budget
    # The reported best is the simulator's error of the reported design.
    best = method.best(a)[0]
    again = simulate(genome_to_pattern(best["genome"]), spec=TINY).top[0]
    assert simulation_error(again, axis_target) == pytest.approx(best["error"])
    errors = [r["best_error"] for r in a.history]
    assert errors == sorted(errors, reverse=True)


def test_curvature_error_is_zero_on_the_target_and_blind_to_offset_and_tilt(axis_target):
    x, y = np.meshgrid(np.arange(15), np.arange(15), indexing="ij")
    tilted = axis_target + 0.003 - 2e-4 * x + 1e-4 * y
    other = simulate(FiberPattern(top=((0, 7, 14, 7),)), spec=TINY).top[0]
    errors = curvature_errors(np.stack([axis_target, tilted, other]), np.where(np.isfinite(axis_target), axis_target,
                                                                               np.nan))
    np.testing.assert_allclose(errors[:2], 0.0, atol=1e-9)
    assert errors[2] > 0.3


def test_the_reported_best_is_the_least_error_whatever_ranks_the_pool(axis_target):
    """Ranked by curvature alone, the pool's first design need not have the least error; the reported best
    must still be the sheet of least error among all simulated, and the history its running minimum."""
    seen = []

    class Recording(Evaluator):
        def score(self, tops, converged, diverged):
            scores = super().score(tops, converged, diverged)
            seen.append(scores.errors)
            return scores

    evaluator = Recording(axis_target, TINY)
    method = Memetic(MemeticConfig(fibers_per_face=3, population=12, generations=10**6, seed=3, curvature=1.0))
    state = method.start(evaluator)
    while state.evaluations + 12 <= 60:
        state = method.step(state, evaluator)
    errors = np.concatenate(seen)
    assert method.best(state)[0]["error"] == errors.min()
    assert [r["best_error"] for r in state.history] == np.minimum.accumulate([e.min() for e in seen]).tolist()
    ranks = state.pool_errors[0]
    assert np.all(np.diff(ranks) >= 0)
    # The pool is ordered by curvature error here, which the height errors of its designs need not follow.
    assert not np.allclose(ranks, [simulation_error(t, axis_target) for t in state.pool_tops[0]])


def test_trials_are_independent(axis_target):
    _, alone, _ = run(axis_target, 36, seed=2, trials=1, population=12)
    _, side, _ = run(axis_target, 36, seed=2, trials=2, population=12)
    assert [r["best_error"] for r in alone.history] == [r["best_error"] for r in side.history if r["trial"] == 0]


def test_trials_in_worker_processes_end_exactly_as_in_one(axis_target, tmp_path):
    """Three trials over two workers, swaps and combinations on, against the same run in one process; then
    a run checkpointed after two generations and resumed by a new search (whose workers take the state
    from the checkpoint) against one never stopped."""
    import pickle

    from optim.trials import TrialError, auto_workers

    # Short patience and designs for the restarts: the workers keep each trial's restart count too.
    later = np.array([[[[[0, 4, 14, 4], [0, 10, 14, 10], [0, 0, 0, 0]], [[7, 0, 7, 14], [0, 0, 0, 0], [0, 0, 0, 0]]]]])

    def search(workers):
        return Memetic(MemeticConfig(fibers_per_face=3, trials=3, seed=4, population=8, generations=10**6,
                                     patience=1), workers=workers, later=later)

    def steps(method, state, evaluator, count):
        for _ in range(count):
            state = method.step(state, evaluator)
        return state

    from scipy.ndimage import gaussian_filter

    class Blur(Evaluator):
        """Sheets at no cost (a blur of the fiber masks): the test is of the bookkeeping, not the physics."""

        def __call__(self, genomes):
            n = self.spec.diameter_voxels
            tops = np.stack([0.01 * gaussian_filter(p.mask("top", n) - p.mask("bottom", n).astype(float), 2)
                             for p in map(genome_to_pattern, genomes)])
            tops[:, ~np.isfinite(self.target)] = np.nan
            self.evaluations += len(genomes)
            ok = np.ones(len(genomes), bool)
            return self.score(tops, ok, ~ok)

    evaluator = Blur(axis_target, TINY)
    serial = search(1)
    one = steps(serial, serial.start(evaluator), evaluator, 4)
    parallel = search(2)
    try:
        state = steps(parallel, parallel.start(evaluator), evaluator, 1)
        saved = pickle.dumps(state)  # what a checkpoint holds
        split = steps(parallel, state, evaluator, 3)
        assert len(parallel._pool.processes) == 2
        parallel._pool.processes[0].kill()
        parallel._pool.processes[0].join()
        with pytest.raises(TrialError, match=r"trials \[0, 1\] died .*if __name__ == \"__main__\":"):
            parallel.step(split, evaluator)
    finally:
        parallel.close()
    assert split.history == one.history and split.evaluations == one.evaluations == 5 * 3 * 8
    assert split.restarts.tolist() == one.restarts.tolist() and one.restarts.max() > 0
    np.testing.assert_array_equal(split.best_genomes, one.best_genomes)
    for t in range(3):
        np.testing.assert_array_equal(split.pool[t], one.pool[t])
        assert split.memo[t] == one.memo[t]
    restarted = int(np.argmax(one.restarts))
    one = serial.step(one, evaluator)  # the restarted trial's next generation takes the restart's design
    assert design_key(later[0, 0], 15) in one.memo[restarted]
    again = search(2)
    try:
        resumed = steps(again, pickle.loads(saved), evaluator, 4)
    finally:
        again.close()
    assert resumed.history == one.history and resumed.memo == one.memo
    np.testing.assert_array_equal(resumed.best_genomes, one.best_genomes)
    assert auto_workers(3, "cpu") == 1 and auto_workers(1, "cuda") == 1 and auto_workers(3, "cuda") >= 1
    with pytest.raises(ValueError, match="workers must be"):
        Memetic(MemeticConfig(), workers=0)


def test_evolve_with_worker_processes_ends_as_without_and_stops_them(tmp_path):
    from optim.run import evolve

    config = MemeticConfig(fibers_per_face=2, trials=2, population=4, generations=2, seed=1)
    plain = evolve(tmp_path / "plain", "saddle", Memetic(config, workers=1), TINY, progress=False)
    method = Memetic(config, workers=2)
    split = evolve(tmp_path / "split", "saddle", method, TINY, progress=False)
    assert split["designs"] == plain["designs"] and split["evaluations"] == plain["evaluations"] == 16
    assert method._pool is None  # evolve closed the workers


def test_finds_a_known_axis_aligned_design():
    """A row fiber on top and a column fiber below, both off the grid's middle (so the design is none of
    the first generation's even lattices), two fibers a face to place: the search must find the design
    itself (under 1 %). Of
    seeds 0-9, 7 reach it within 480 sheets (0, 1, 4, 5, 7, 8, 9); seed 4 by 48 sheets. The others settle at
    2.8-3.6 %. (Of the row and column through the middle, which the first generation's even lattices hold,
    the search without them found the design at 5 seeds of 10, and without the merge move only at one.)"""
    design = FiberPattern(top=((0, 4, 14, 4),), bottom=((10, 0, 10, 14),))
    target = simulate(design, spec=TINY).top[0]
    evaluator = Evaluator(target, TINY)
    method = Memetic(MemeticConfig(fibers_per_face=2, population=16, generations=15, seed=4))
    state = method.start(evaluator)
    while state.generation + 1 < 15:
        state = method.step(state, evaluator)
    best = method.best(state)[0]
    assert best["error"] < 0.01, f"best error {best['error']:.2%} after {state.evaluations} sheets"
    pattern = genome_to_pattern(best["genome"])
    assert pattern.mask("top", 15)[:, 4].sum() >= 13 and pattern.mask("bottom", 15)[10, :].sum() >= 13


def test_even_lattices_are_the_textbook_layouts_and_start_the_search():
    """x^2 - y^2 asks for rows on top and columns below at the hand's spacing, every count pair with the
    equal ones first; the paper's hand saddle is among them on both its grids. A cylinder asks for one face,
    a monkey saddle (no quadric) and a target only partly a quadric for none. The first generation holds
    them, within its size."""
    for n in (25, 50):
        spec = SheetSpec(diameter_voxels=n)
        saddle_like = target_quadric(from_function(lambda x, y: 0.01 * (x ** 2 - y ** 2), spec))
        layouts = even_lattices(saddle_like, 5, n)
        assert len(layouts) == 25  # 5 x 5 count pairs, snapped only: the quadric's directions are the axes
        counts = [tuple(int(fiber_mask(f, n).any()) for f in face) for face in layouts[0]]
        assert [sum(c) for c in counts] == [1, 1]
        assert [sum(sum(fiber_mask(f, n).any() for f in face) for face in g) for g in layouts[:5]] == [2, 4, 6, 8, 10]
        rows = [12, 25, 37] if n == 50 else [6, 12, 18]
        hand = np.zeros((2, 5, 4), np.int64)
        hand[0, :3] = [(0, r, n - 1, r) for r in rows]
        hand[1, :3] = [(r, 0, r, n - 1) for r in rows]
        np.testing.assert_array_equal(layouts[2], hand)
    n = 25
    spec = SheetSpec(diameter_voxels=n)
    cylinder = even_lattices(target_quadric(from_function(lambda x, y: 0.01 * x ** 2, spec)), 5, n)
    assert len(cylinder) == 5 and not any(fiber_mask(f, n).any() for g in cylinder for f in g[1])
    assert even_lattices(target_quadric(from_function(lambda x, y: 0.01 * (x ** 3 - 3 * x * y ** 2), spec)), 5, n) == []
    # A quadric that explains most of a target but not nearly all (here about 0.8) lays none either.
    mixed = target_quadric(from_function(lambda x, y: 0.01 * (x * x - y * y) + 0.006 * (x ** 3 - 3 * x * y * y), spec))
    assert 0.5 < mixed.fit < 0.95 and even_lattices(mixed, 5, n) == []
    # A saddle turned by 45 degrees: chords along its diagonals come first, then rows over columns (the
    # snapped faces perpendicular, even where the two axes tie).
    turned = even_lattices(target_quadric(from_function(lambda x, y: 0.01 * ((x + y) ** 2 - (x - y) ** 2), spec)),
                           5, n)
    assert len(turned) == 50
    top, bottom = (face[0] for face in turned[0])
    assert abs(top[2] - top[0]) == abs(top[3] - top[1]) and abs(bottom[2] - bottom[0]) == abs(bottom[3] - bottom[1])
    assert (top[2] - top[0]) * (top[3] - top[1]) * (bottom[2] - bottom[0]) * (bottom[3] - bottom[1]) < 0
    top, bottom = (face[0] for face in turned[25])
    assert {top[1] == top[3], bottom[1] == bottom[3]} == {True, False}  # a row over a column, or the reverse
    # The row and column through the middle of a 15-voxel sheet are the first layout: found at once.
    target = simulate(FiberPattern(top=((0, 7, 14, 7),), bottom=((7, 0, 7, 14),)), spec=TINY).top[0]
    evaluator = Evaluator(target, TINY)
    state = Memetic(MemeticConfig(fibers_per_face=2, population=16, seed=0)).start(evaluator)
    assert state.evaluations == 16 and state.best_errors[0] < 1e-9
    initial = np.zeros((15, 2, 2, 4), np.int64)
    initial[:, 0, 0] = [(0, r, 14, r) for r in range(15)]
    full = Memetic(MemeticConfig(fibers_per_face=2, population=16, seed=0), initial=initial).start(evaluator)
    assert full.evaluations == 16 and full.best_errors[0] < 1e-9  # the one slot left holds the first layout


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="elites must be"):
        MemeticConfig(population=8, elites=9)
    with pytest.raises(ValueError, match="polish must be"):
        MemeticConfig(polish=1.5)
    with pytest.raises(ValueError, match="patience must be"):
        MemeticConfig(patience=0)
    with pytest.raises(ValueError, match="screen must be"):
        MemeticConfig(screen=0)
    with pytest.raises(ValueError, match=r"swap must be a fraction in \[0, 1 - polish\] \(0.75\)"):
        MemeticConfig(swap=0.9)
    with pytest.raises(ValueError, match=r"\(0.25\), got 0.5 \(polish and swap are shares of one generation"):
        MemeticConfig(polish=0.75)  # the default swap share no longer fits: the message says what to lower
    with pytest.raises(ValueError, match=r"combine must be a fraction in \[0, 1 - polish - swap\] \(0.25\)"):
        MemeticConfig(combine=0.5)
    with pytest.raises(ValueError, match=r"niche must be a fraction in \[0, 1\)"):
        MemeticConfig(niche=1.0)
    with pytest.raises(ValueError, match=r"curvature must be a weight in \[0, 1\]"):
        MemeticConfig(curvature=1.5)
    with pytest.raises(ValueError, match="surrogate must be one of plate, learned, blend, got .ridge."):
        MemeticConfig(surrogate="ridge")
    with pytest.raises(ValueError, match="designs must be"):
        MemeticConfig(designs=-1)
    with pytest.raises(ValueError, match=r"lattice must be a share of the fresh designs in \[0, 1\]"):
        MemeticConfig(lattice=1.5)
    with pytest.raises(ValueError, match=r"shift_order must be a face's nematic order in \[0, 1\]"):
        MemeticConfig(shift_order=1.5)
    with pytest.raises(ValueError, match=r"shift must be a share of the polish in \[0, 1\]"):
        MemeticConfig(shift=1.5)
    with pytest.raises(ValueError, match=r"relay must be a fraction in \[0, 1 - polish - swap - combine\] \(0.125\)"):
        MemeticConfig(relay=0.25)
    assert MemeticConfig(population=4).elites == 4


def test_the_pool_keeps_one_design_per_niche():
    """The best design is always kept; a design that shares most of its fiber voxels with a better kept one
    is skipped, however good; one unlike both is kept; with niche 0 the pool is simply the best."""
    n = 15
    best = np.array([[[0, 4, 14, 4], [0, 10, 14, 10]], [[7, 0, 7, 14], [3, 0, 3, 14]]])
    near = best.copy()
    near[1, 1] = [11, 0, 11, 14]  # one fiber of four moved: three quarters of the voxels shared
    other = np.array([[[4, 0, 4, 14], [10, 0, 10, 14]], [[0, 7, 14, 7], [0, 2, 14, 2]]])
    keys = [design_key(g, n) for g in (best, near, other)]
    assert distinct(keys, 3, 0.5).tolist() == [0, 2]
    assert distinct(keys, 1, 0.5).tolist() == [0]
    assert distinct(keys, 3, 0.0).tolist() == [0, 1, 2]
    assert distinct(keys, 3, 0.9).tolist() == [0, 1, 2]  # 3/4 shared is below a niche of 0.9


def test_fiber_masks_of_the_moves_use_the_disc():
    # A fiber moved wholly off the disc by 'drop' leaves the sheet with no fiber voxel there.
    rng = np.random.default_rng(0)
    genome = np.array([[[0, 12, 24, 12]], [[12, 0, 12, 24]]])
    for _ in range(20):
        child = apply_move("drop", rng, genome, 25, genome)
        assert sum(fiber_mask(f, 25).sum() for f in child.reshape(-1, 4)) == 25


def test_initial_design_is_simulated_first(axis_target):
    """A design handed in (a policy's, to refine) is in the first generation, so the run starts from it."""
    known = np.array([[[0, 4, 14, 4], [0, 10, 14, 10], [0, 0, 0, 0]], [[7, 0, 7, 14], [0, 0, 0, 0], [0, 0, 0, 0]]])
    evaluator = Evaluator(axis_target, TINY)
    method = Memetic(MemeticConfig(fibers_per_face=3, population=8, seed=0), initial=known)
    state = method.start(evaluator)
    assert state.evaluations == 8
    assert state.best_errors[0] < 0.01
    with pytest.raises(ValueError, match="off the 15-voxel grid"):
        Memetic(MemeticConfig(fibers_per_face=3, population=8), initial=known + 20).start(evaluator)
    with pytest.raises(ValueError, match="shape"):
        Memetic(MemeticConfig(fibers_per_face=3, population=8), initial=known[:, :2])


def test_a_restart_starts_from_the_next_given_designs(axis_target):
    """The designs handed in for restarts (a mask net's further decodes) lead the generation after each
    restart, in order, and only then; a search without them never simulates them."""
    exact = np.array([[[0, 4, 14, 4], [0, 10, 14, 10], [0, 0, 0, 0]], [[7, 0, 7, 14], [0, 0, 0, 0], [0, 0, 0, 0]]])
    first = np.array([[[0, 1, 14, 1], [0, 0, 0, 0], [0, 0, 0, 0]], [[2, 0, 2, 14], [0, 0, 0, 0], [0, 0, 0, 0]]])
    key = design_key(exact, 15)
    evaluator = Evaluator(axis_target, TINY)
    config = MemeticConfig(fibers_per_face=3, population=8, patience=1, lattice=0.0, seed=0)
    later = np.stack([exact[None], exact[None]])  # the second restart's is simulated already: not again
    runs = {}
    for name, given in (("later", later), ("none", None)):
        method = Memetic(config, initial=first, later=given)
        state, memos = method.start(evaluator), []
        while state.restarts[0] < 2:
            memos.append((int(state.restarts[0]), key in state.memo[0], state.evaluations))
            state = method.step(state, evaluator)
        runs[name] = memos
    # Before the first restart neither run has the exact design; the run given it has it at once after.
    restarted = [i for i, (r, _, _) in enumerate(runs["later"]) if r == 1][0]
    assert not any(known for r, known, _ in runs["later"][:restarted])
    assert restarted + 1 < len(runs["later"]) and all(known for r, known, _ in runs["later"][restarted + 1:])
    assert not any(known for _, known, _ in runs["none"])
    assert all(e == 8 * (i + 1) for i, (_, _, e) in enumerate(runs["later"]))  # the budget stays exact
    with pytest.raises(ValueError, match=r"restarts' designs must have shape \(r, j, 2, 3, 4\)"):
        Memetic(config, later=exact)
    with pytest.raises(ValueError, match="9 designs a restart do not fit a generation of 8"):
        Memetic(config, later=np.stack([np.stack([exact] * 9)]))
    with pytest.raises(ValueError, match="off the 15-voxel grid"):
        Memetic(config, later=later + 20).start(evaluator)


def test_patience_on_restart_gives_every_start_the_whole_patience(axis_target):
    """patience_on="trial" restarts a pool that does not beat the trial's best within the patience, so with a
    patience of one it restarts in consecutive generations; "restart" counts from the pool's own start, whose
    first generation always improves on it, so it never does, and restarts less."""
    evaluator = Evaluator(axis_target, TINY)
    counts = {}
    for on in ("trial", "restart"):
        method = Memetic(MemeticConfig(fibers_per_face=3, population=8, patience=1, seed=0, patience_on=on))
        state, seen = method.start(evaluator), []
        for _ in range(12):
            state = method.step(state, evaluator)
            seen.append(int(state.restarts[0]))
        steps = np.diff([0] + seen)
        counts[on] = (seen[-1], bool(np.any(steps[1:] & steps[:-1])))
    assert counts["trial"][1] and not counts["restart"][1]
    assert counts["restart"][0] < counts["trial"][0]
    with pytest.raises(ValueError, match="patience_on must be one of trial, restart"):
        MemeticConfig(patience_on="pool")


def test_known_designs_start_the_pool_and_cost_no_sheets(axis_target):
    """Designs whose shapes are known already (a library's) are in the pool, the memo and the surrogate's data
    before any sheet, so the first generation moves from them and never simulates them again."""
    exact = np.array([[[0, 4, 14, 4], [0, 10, 14, 10], [0, 0, 0, 0]], [[7, 0, 7, 14], [0, 0, 0, 0], [0, 0, 0, 0]]])
    other = np.array([[[0, 2, 14, 2], [0, 0, 0, 0], [0, 0, 0, 0]], [[3, 0, 3, 14], [0, 0, 0, 0], [0, 0, 0, 0]]])
    tops = simulate([genome_to_pattern(g) for g in (other, exact)], spec=TINY).top
    evaluator = Evaluator(axis_target, TINY)
    config = MemeticConfig(fibers_per_face=3, population=8, seed=0)
    method = Memetic(config, known=(np.stack([other, exact]), tops))
    state = method.start_state(evaluator)
    assert state.evaluations == 0 and state.generation == -1
    assert state.best_errors[0] == 0.0 and np.array_equal(state.best_genomes[0], exact)
    assert len(state.pool[0]) == 2 and len(state.data[0][0]) == 2
    state = method.step(state, evaluator)
    assert state.evaluations == 8  # the generation is all new sheets; neither known design is among them
    kids = method.propose(state, evaluator)
    assert design_key(exact, 15) not in {design_key(k, 15) for k in kids}
    # The same seed gives the same run.
    again = Memetic(config, known=(np.stack([other, exact]), tops))
    a, b = method.step(method.start_state(evaluator), evaluator), again.step(again.start_state(evaluator), evaluator)
    assert np.array_equal(a.pool[0], b.pool[0])
    with pytest.raises(ValueError, match="known designs must be"):
        Memetic(config, known=(exact, tops))
    with pytest.raises(ValueError, match="not of the 15-voxel sheet"):
        Memetic(config, known=(np.stack([other, exact]), tops[:, :11, :11])).start_state(evaluator)


def test_given_designs_beside_enough_known_ones_fill_a_screened_first_generation(axis_target):
    """Known designs enough for the surrogate screen the first generation; the designs handed in are simulated
    whatever it says, and when they are nearly the whole generation the swaps get only what they leave."""
    rng = np.random.default_rng(3)
    known = rng.integers(0, 15, size=(8, 2, 3, 4))
    tops = simulate([genome_to_pattern(g) for g in known], spec=TINY).top
    given = rng.integers(0, 15, size=(7, 2, 3, 4))
    method = Memetic(MemeticConfig(fibers_per_face=3, population=8, seed=0), initial=given, known=(known, tops))
    evaluator = Evaluator(axis_target, TINY)
    state = method.start_state(evaluator)
    kids = method.propose(state, evaluator)
    assert len(kids) == 8
    assert {design_key(g, 15) for g in given} <= {design_key(k, 15) for k in kids}
    state = method.absorb(state, evaluator(kids), 15)
    assert state.evaluations == 8


@pytest.fixture
def additive(monkeypatch):
    """Unweighted bonds, which add up fiber by fiber: weighted by run length, two crossing fibers merge their
    runs, so a face's features are not the sum of its fibers' (by up to a tenth) and a world linear in them
    is not linear in the fibers, which the swaps and the designs assume."""
    monkeypatch.setattr(surrogate, "RUN_LENGTH", 0.0)


def linear_world(seed: int, outputs: int, truth: np.ndarray, n: int):
    """A model fitted to heights exactly linear in the bond features, a catalog that holds the fibers of
    ``truth``, their effects, the exact heights of a design and the outputs read."""
    rng = np.random.default_rng(seed)
    designs = np.stack([rng.integers(0, n, size=(2, 2, 4)) for _ in range(80)])
    weights = rng.normal(size=(bond_features(designs[:1], n).shape[1], outputs))
    model = ShapeModel(bond_features(designs, n), bond_features(designs, n) @ weights)
    fibers = np.concatenate([swap_catalog(rng, n, 64), truth.reshape(-1, 4)])
    gain = fiber_effects(model, fiber_features(fibers, n), np.arange(outputs), lambda v: v)
    return model, fibers, gain, lambda g: (bond_features(g[None], n) @ weights)[0], np.arange(outputs)


def test_a_swap_finds_the_missing_fiber_where_the_response_is_linear(additive):
    """Heights that are exactly linear in the bond features: the one-fiber swap the model ranks first is
    the target design's own fiber, and the greedy chain from the best first swap restores a design two
    fibers away."""
    n = 15
    truth = np.array([[[0, 4, 14, 4], [2, 2, 9, 12]], [[7, 0, 7, 14], [0, 0, 0, 0]]])
    model, fibers, gain, height, outputs = linear_world(4, 30, truth, n)
    one = truth.copy()
    one[0, 1] = [5, 5, 5, 5]
    kids = swap_children(model, one, height(one) - height(truth), fibers, gain, outputs, lambda v: v, n, 8)
    chains = SWAP_GREEDY * (SWAP_DEPTH - 1)  # the greedy chains' children come first, then single swaps
    assert design_key(kids[chains], n) == design_key(truth, n)
    two = one.copy()
    two[1, 0] = [14, 3, 14, 11]
    kids = swap_children(model, two, height(two) - height(truth), fibers, gain, outputs, lambda v: v, n, 8)
    assert design_key(kids[0], n) == design_key(truth, n)
    changed = [int((k != two).any(axis=-1).sum()) for k in kids]
    assert set(changed[:chains]) <= {2, 3} and set(changed[chains:]) == {1}


def test_a_design_laid_by_a_linear_model_is_the_target_design(additive):
    """Where the heights are exactly linear in the bond features and the catalog holds the target's fibers,
    laying fibers from none by the model's predicted miss rebuilds the target design."""
    n = 15
    truth = np.array([[[0, 4, 14, 4], [2, 2, 9, 12]], [[7, 0, 7, 14], [1, 3, 13, 5]]])
    _, fibers, gain, height, _ = linear_world(2, 40, truth, n)
    empty = np.zeros((2, 2, 4), np.int64)  # the inert fiber: off the disc
    got = designed(empty, height(empty) - height(truth), fibers, gain)
    assert design_key(got, n) == design_key(truth, n)


def test_combining_finds_the_pair_that_no_single_change_suggests():
    """Two changes that each make the miss worse but together cancel it are found first; every child holds
    two to COMBINE_DEPTH changes."""
    base = np.zeros((2, 3, 4), np.int64)
    residual = np.array([1.0, -1.0, 0.0, 0.0], np.float32)
    slots = np.array([[0, 0], [1, 2], [0, 1], [0, 0]])
    fibers = np.array([[1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 3, 3], [4, 4, 4, 4]])
    delta = np.array([[-1.0, 0.0, 2.0, 0.0],  # alone: L1 from 2 to 3
                      [0.0, 1.0, -2.0, 0.0],  # alone: 3; with the first: 0
                      [0.0, 0.0, 0.0, 0.5],  # alone: 2.5
                      [-1.0, 1.0, 0.0, 0.0]],  # exact alone, but on the first one's fiber
                     np.float32)
    assert np.abs(residual[None] + delta).sum(axis=1)[:3].min() > np.abs(residual).sum()
    kids = combined_children(Changes(base, slots, fibers, delta), residual, count=4)
    first = base.copy()
    first[0, 0], first[1, 2] = fibers[0], fibers[1]
    assert np.array_equal(kids[0], first)
    for kid in kids:
        changed = np.argwhere((kid != base).any(axis=-1))
        assert 2 <= len(changed) <= COMBINE_DEPTH
    assert combined_children(Changes(base, slots[:1], fibers[:1], delta[:1]), residual, count=4) == []


def test_changes_carry_to_the_new_best():
    """When the best becomes one of its own changes, the other changes of that fiber become differences
    from it, the change it made goes, and changes of other fibers stay."""
    base = np.zeros((2, 2, 4), np.int64)
    slots = np.array([[0, 0], [0, 0], [1, 1]])
    fibers = np.array([[1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 3, 3]])
    delta = np.array([[1.0, 0.0], [3.0, 1.0], [0.0, 5.0]], np.float32)
    best = base.copy()
    best[0, 0] = fibers[0]
    moved = Changes(base, slots, fibers, delta).rebase(best)
    assert np.array_equal(moved.base, best)
    assert np.array_equal(moved.fibers, fibers[1:])
    np.testing.assert_allclose(moved.delta, [[2.0, 1.0], [0.0, 5.0]])
    other = best.copy()
    other[0, 0], other[0, 1] = [7, 7, 7, 7], [8, 8, 8, 8]  # not one of the changes: that fiber's go
    assert np.array_equal(Changes(base, slots, fibers, delta).rebase(other).fibers, fibers[2:])
