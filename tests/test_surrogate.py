"""The surrogate that screens the memetic search's candidates: its features, its fit, and a screened run."""

import numpy as np

from optim import surrogate
from optim.surrogate import RUN_LENGTH, ShapeModel, bond_features, disc_heights, fiber_features, full_tops, run_weights
from sim.fibers import fiber_mask


def test_bond_features_see_connected_fiber_voxels_only():
    n = 25
    row = np.array([[[0, 12, 24, 12]], [[0, 0, 0, 0]]])  # a top row: bonds along one axis
    column = np.array([[[12, 0, 12, 24]], [[0, 0, 0, 0]]])
    diagonal = np.array([[[4, 4, 20, 20]], [[0, 0, 0, 0]]])  # voxels touch at corners only: no bond
    bottom = row[::-1]
    f = bond_features(np.stack([row, column, diagonal, bottom]), n).reshape(4, 2, 2, n, n)
    assert f[0, 0, 0].sum() > 0 and f[0, 0, 1].sum() == 0 and f[0, 1].sum() == 0  # top face, one direction
    assert f[1, 0, 1].sum() > 0 and f[1, 0, 0].sum() == 0  # the other direction
    assert f[2].sum() == 0
    np.testing.assert_allclose(f[3, 1], f[0, 0])  # the same fiber below
    # Pooled to at most 25 cells a side on larger sheets.
    assert bond_features(np.zeros((1, 2, 1, 4), int), 50).shape == (1, 2 * 2 * 25 * 25)


def test_a_bond_weighs_by_the_length_of_its_straight_run():
    """Each bond weighs 1 - exp(-L / RUN_LENGTH), L the bonds in its run: counted here run by run along a
    scan line, against the vectorised count, on both axes and on a stepped fiber's short runs."""
    rng = np.random.default_rng(0)
    bonds = rng.random((3, 9, 11)) < 0.6
    for axis in (1, 2):
        want = np.zeros(bonds.shape)
        lines = np.moveaxis(bonds, axis, -1)
        out = np.moveaxis(want, axis, -1)  # a view: filled in place
        for index in np.ndindex(lines.shape[:-1]):
            line, i = lines[index], 0
            while i < len(line):
                end = i
                while end < len(line) and line[end]:
                    end += 1
                out[index][i:end] = 1 - np.exp(-(end - i) / 2.5)
                i = max(end, i + 1)
        np.testing.assert_allclose(run_weights(bonds, axis, 2.5), want, rtol=1e-6)
    # A shallow stepped fiber is short runs: each of its bonds weighs less than a straight row's.
    n = 25
    stepped = fiber_mask((0, 4, 24, 14), n)
    runs = stepped[:-1] & stepped[1:]
    row = np.zeros((n - 1, n), bool)
    row[:, 12] = True
    assert run_weights(runs, 0, RUN_LENGTH)[runs].max() < run_weights(row, 0, RUN_LENGTH)[row].min()


def test_unweighted_bonds_when_the_run_length_is_zero(monkeypatch):
    genome = np.array([[[0, 12, 24, 12]], [[0, 0, 0, 0]]])
    weighted = bond_features(genome[None], 25)
    monkeypatch.setattr(surrogate, "RUN_LENGTH", 0.0)
    plain = bond_features(genome[None], 25)
    # A rim-to-rim row is one run of 24 bonds: its weight is all but 1, so the two nearly agree.
    np.testing.assert_allclose(weighted, plain * (1 - np.exp(-24 / RUN_LENGTH)), rtol=1e-5, atol=1e-7)


def test_the_model_is_exact_on_a_linear_response_and_picks_its_ridge():
    rng = np.random.default_rng(0)
    x = rng.random((60, 20))
    w = rng.normal(size=(20, 30))
    y = x @ w + 0.5
    model = ShapeModel(x, y)
    test = rng.random((5, 20))
    np.testing.assert_allclose(model.predict(test), test @ w + 0.5, rtol=0, atol=0.05)
    assert model.ridge == min(model.ridge, 1e-3)
    # With pure noise to fit, the leave-one-out choice shrinks hard.
    assert ShapeModel(x, rng.normal(size=(60, 30))).ridge >= 1.0


def test_the_leave_one_out_error_is_the_error_on_new_sheets():
    """The ridge is picked by the leave-one-out error, and the blend with the plate weighs by it, so it must
    estimate the error on data the model has not seen, at every ridge (it once counted the fitted mean's
    direction as shrunk, which made a tiny ridge look 10^4 times better than it is)."""
    rng = np.random.default_rng(5)
    w = rng.normal(size=(40, 20))
    x, test = rng.random((60, 40)), rng.random((4000, 40))
    noise = lambda m: rng.normal(scale=2.0, size=(m, 20))  # noqa: E731
    model = ShapeModel(x, x @ w + noise(60))
    cols = model.loo_outputs
    fresh = np.mean((model.predict(test)[:, cols] - (test @ w + noise(4000))[:, cols]) ** 2)
    assert 0.75 < model.loo_error / fresh < 1.33


def test_disc_heights_round_trip():
    tops = np.random.default_rng(1).random((3, 15, 15))
    back = full_tops(disc_heights(tops), 15)
    inside = back != 0
    np.testing.assert_allclose(back[inside], tops[inside], rtol=1e-6)


def test_fiber_features_are_one_face_of_bond_features():
    n = 25
    fibers = np.array([[0, 12, 24, 12], [3, 3, 20, 9], [12, 0, 12, 24]])
    genomes = np.zeros((3, 2, 1, 4), int)
    genomes[:, 0, 0] = fibers
    half = fiber_features(fibers, n).shape[1]
    np.testing.assert_allclose(fiber_features(fibers, n), bond_features(genomes, n)[:, :half])
    assert half == bond_features(genomes, n).shape[1] // 2


def test_the_model_change_is_its_prediction_difference():
    rng = np.random.default_rng(3)
    x, y = rng.random((40, 12)), rng.random((40, 7))
    model = ShapeModel(x, y)
    a, b = rng.random(12), rng.random(12)
    b[:6] = a[:6]  # only the second block differs
    got = model.change((b - a)[None, 6:], slice(6, 12))[0]
    np.testing.assert_allclose(got, model.predict(b[None])[0] - model.predict(a[None])[0], atol=1e-12)
    np.testing.assert_allclose(model.change((b - a)[None, 6:], slice(6, 12), np.array([1, 4]))[0], got[[1, 4]])
