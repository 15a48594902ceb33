"""The bending plate that screens the memetic search's candidates: its operator, its fit, and the physics it
is meant to get right."""

import numpy as np
import pytest

from optim.evaluate import genome_to_pattern
from optim.ga import random_genomes
from optim.plate import PlateModel, bend_basis
from optim.surrogate import bond_features, disc_heights
from sim import SheetSpec, simulate
from sim.grid import disc_mask
from sim.metrics import plane_basis, remove_plane


@pytest.mark.parametrize("n", [15, 50])
def test_a_uniform_rest_curvature_bends_the_plate_into_its_parabola(n):
    """Unit curvature along axis 0 over every cell: h = x^2 / 2 meets it exactly, so that is the plate."""
    basis = bend_basis(n)
    disc = disc_mask(n)
    i, _ = np.nonzero(disc)
    parabola = remove_plane(0.5 * (i - (n - 1) / 2) ** 2, plane_basis(n, disc))
    np.testing.assert_allclose(basis[0].sum(axis=0), parabola, atol=1e-6 * np.abs(parabola).max())
    # The disc is symmetric under a transpose, which swaps the axes.
    along_1 = np.zeros((n, n))
    along_1[disc] = basis[1].sum(axis=0)
    np.testing.assert_allclose(along_1.T[disc], parabola, atol=1e-6 * np.abs(parabola).max())


def test_the_fit_recovers_known_scales_and_its_change_is_its_prediction_difference():
    n, rng = 15, np.random.default_rng(0)
    genomes = random_genomes(rng, 24, 3, n)
    x = bond_features(genomes, n).astype(np.float64)
    basis = bend_basis(n).reshape(-1, int(disc_mask(n).sum()))
    b = len(basis)
    offset = 1e-3 + 1e-4 * rng.random(basis.shape[1])
    y = 2e-3 * x[:, :b] @ basis - 1.5e-3 * x[:, b:] @ basis + offset
    model = PlateModel(x, y, n)
    np.testing.assert_allclose(model.scales, [2e-3, -1.5e-3], rtol=1e-6)
    np.testing.assert_allclose(model.predict(x), y, atol=1e-9)
    a, c = x[0], x[1].copy()
    c[:b] = a[:b]  # only the bottom face differs
    got = model.change((c - a)[None, b:], slice(b, 2 * b))[0]
    np.testing.assert_allclose(got, model.predict(c[None])[0] - model.predict(a[None])[0], atol=1e-12)
    with pytest.raises(ValueError, match="features"):
        PlateModel(x[:, :b], y, n)


def test_fitted_to_a_few_simulated_sheets_it_predicts_others():
    """Fitted to 12 random 5 + 5 designs, the plate explains most of the shape of 8 others (less their
    planes): the screen's whole premise. The learned surrogate needs about ten times the sheets for this."""
    n = 15
    spec = SheetSpec(diameter_voxels=n)
    genomes = random_genomes(np.random.default_rng(3), 20, 5, n)
    result = simulate([genome_to_pattern(g) for g in genomes], spec=spec)
    assert result.converged.all()
    x, y = bond_features(genomes, n), disc_heights(result.top).astype(np.float64)
    model = PlateModel(x[:12], y[:12], n)
    assert model.scales[0] > 0 > model.scales[1]  # top fibers curl the sheet up, bottom ones down
    plane = plane_basis(n, disc_mask(n))
    miss = remove_plane(model.predict(x[12:]) - y[12:], plane)
    relief = remove_plane(y[12:], plane)
    assert 1 - (miss ** 2).sum() / (relief ** 2).sum() > 0.5
