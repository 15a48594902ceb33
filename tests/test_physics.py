"""Physical invariants and the comparison with Voxelyze's equilibrium shapes."""

import json
from pathlib import Path

import numpy as np
import pytest

from sim import RelaxConfig, Relaxer, SheetModel, make_grid, simulate
from sim.fibers import FiberPattern

from .conftest import REFERENCE, SMALL, reference

# Normalized error sum|s - t| / sum|t| of the top layer against Voxelyze; the bound (goal 2 %).
VOXELYZE_TOLERANCE = 0.05


def normalized_error(ours, ref):
    inside = np.isfinite(ref)
    return np.abs(ours[inside] - ref[inside]).sum() / np.abs(ref[inside]).sum()


def quadratic_curvatures(top):
    """Curvatures d2z/dx2 and d2z/dy2 (1/m) of a least-squares quadratic fit over the disc."""
    n = top.shape[0]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    inside = np.isfinite(top)
    x, y = (i[inside] - (n - 1) / 2) * 0.0028, (j[inside] - (n - 1) / 2) * 0.0028
    a = np.stack([np.ones_like(x), x, y, x * x, y * y, x * y], axis=1)
    coef = np.linalg.lstsq(a, top[inside], rcond=None)[0]
    return 2 * coef[3], 2 * coef[4]


def test_the_voxelyze_references_ship_with_the_tests_and_share_our_grid():
    # In the repository itself, whatever FIBERSHEET_REFERENCE says: a plain clone runs the comparisons.
    shipped = Path(__file__).resolve().parent / "data" / "voxelyze"
    runs = json.loads((shipped / "runs.json").read_text())
    assert set(runs) == {"hand_saddle", "hand_saddle_d25", "no_fibers"}
    for run, info in runs.items():
        for kind in ("aligned", "material"):
            assert (shipped / f"{run}_{kind}.npy").is_file()
        n = info["grid_n"]
        grid = make_grid(n)
        assert (grid.voxel_count, grid.bond_count) == (info["n_voxels"], info["n_links"])
        assert reference(run).shape == reference(run, "material").shape == (3, n, n)
    assert (REFERENCE / "fibers.json").is_file()


def test_every_sheet_settles_with_finite_heights(small_batch):
    _, result = small_batch
    assert result.converged.all() and not result.diverged.any()
    assert (result.residual < RelaxConfig().tolerance).all()
    inside = np.isfinite(reference("hand_saddle_d25")[2])
    assert np.isfinite(result.heights[:, :, inside]).all()
    assert np.isnan(result.heights[:, :, ~inside]).all()


def test_no_fibers_stays_flat(small_batch):
    idx, result = small_batch
    flat, saddle = result.top[idx["none"]], result.top[idx["saddle"]]
    # The rim effect is about 0.2 mm at any size while the small saddle's relief is 2.8x lower than the
    # full sheet's, so the 1 % bound of the full sheet (tested below) becomes 1.5 % here.
    assert np.nanmax(flat) - np.nanmin(flat) < 0.015 * (np.nanmax(saddle) - np.nanmin(saddle))
    # The whole top rises by half the middle layer's thickness growth (0.15 voxel), as in Voxelyze.
    assert np.nanmean(flat) == pytest.approx(0.15 * 0.0028, rel=0.1)


def test_hand_design_makes_a_saddle(small_batch):
    idx, result = small_batch
    kx, ky = quadratic_curvatures(result.top[idx["saddle"]])
    assert kx * ky < 0
    assert kx > 5 and ky < -5  # top fibers along x: the sheet curls up along x, down along y


def test_mirroring_the_fibers_mirrors_the_shape(small_batch):
    idx, result = small_batch
    scale = np.nanmax(np.abs(result.top[idx["asym"]]))
    mirrored = result.heights[idx["asym_mirrored"]][:, ::-1, :]
    assert np.nanmax(np.abs(mirrored - result.heights[idx["asym"]])) < 0.01 * scale


def test_swapping_faces_negates_the_heights(small_batch):
    idx, result = small_batch
    for name in ("saddle", "asym"):
        h, swapped = result.heights[idx[name]], result.heights[idx[f"{name}_swapped"]]
        scale = np.nanmax(np.abs(h))
        # Swapping faces reflects the sheet through its mid-plane: the top layer of one is the
        # bottom layer of the other, with the heights negated.
        assert np.nanmax(np.abs(swapped[2] + h[0])) < 0.01 * scale
        assert np.nanmax(np.abs(swapped[1] + h[1])) < 0.01 * scale


def test_matches_voxelyze_on_the_25_voxel_sheet(small_batch):
    idx, result = small_batch
    ref = reference("hand_saddle_d25")
    assert (result.materials[idx["saddle"]] == reference("hand_saddle_d25", "material")).all()
    assert normalized_error(result.top[idx["saddle"]], ref[2]) <= VOXELYZE_TOLERANCE


def test_matches_voxelyze_on_the_full_50_voxel_sheet(full_saddle):
    ref = reference("hand_saddle")
    assert full_saddle.converged.all()
    assert (full_saddle.materials[0] == reference("hand_saddle", "material")).all()
    assert normalized_error(full_saddle.top[0], ref[2]) <= VOXELYZE_TOLERANCE
    for layer in range(3):  # every layer, not just the compared one
        assert normalized_error(full_saddle.heights[0, layer], ref[layer]) <= VOXELYZE_TOLERANCE


def test_no_fibers_matches_voxelyze_flat_sheet():
    ref = reference("no_fibers")
    result = simulate(FiberPattern())
    assert (result.materials[0] == reference("no_fibers", "material")).all()
    top = result.top[0]
    assert np.nanmax(top) - np.nanmin(top) < 0.01 * 0.0509  # under 1 % of the hand saddle's range
    assert np.nanmean(top) == pytest.approx(np.nanmean(ref[2]), rel=0.05)


def test_internal_forces_conserve_momentum():
    """At an arbitrary deformed state the bond forces sum to zero force and zero torque."""
    model = SheetModel.build([FiberPattern(top=((2, 3, 20, 18),), bottom=((0, 12, 24, 12),))], SMALL)
    relaxer = Relaxer(model, RelaxConfig())
    rng = np.random.default_rng(1)
    V = model.grid.voxel_count
    relaxer.state.disp.assign(rng.normal(scale=2e-4, size=(1, V, 3)))
    q = np.concatenate([rng.normal(scale=0.05, size=(1, V, 3)), np.ones((1, V, 1))], axis=2)
    relaxer.state.rot.assign((q / np.linalg.norm(q, axis=2, keepdims=True)).astype(np.float32))
    relaxer.actuation.fill_(0.7)
    relaxer._step()
    x = model.grid.rest_positions(model.voxel_size_m) + relaxer.state.disp.numpy()[0]
    f = relaxer.force.numpy()[0].astype(np.float64)
    m = relaxer.moment.numpy()[0].astype(np.float64)
    scale = np.abs(f).max()
    assert scale > 1e-3  # the state is far from equilibrium
    assert np.abs(f.sum(axis=0)).max() < 1e-5 * scale * V
    torque = (np.cross(x - x.mean(axis=0), f) + m).sum(axis=0)
    assert np.abs(torque).max() < 1e-5 * scale * V * 0.0028


def test_free_sheet_does_not_drift_or_spin():
    """Undamped stepping of a free, asymmetric sheet keeps zero linear and angular momentum."""
    from tests.conftest import ASYMMETRIC

    model = SheetModel.build([ASYMMETRIC], SMALL)
    dynamics = RelaxConfig(method="damped", damping=0.0, dt_start=0.5, dt_max=0.5, ramp_steps=100, max_steps=400)
    relaxer = Relaxer(model, dynamics)
    relaxer.run()
    x = model.grid.rest_positions(model.voxel_size_m) + relaxer.state.disp.numpy()[0]
    v = relaxer.state.vel.numpy()[0].astype(np.float64)
    w = relaxer.state.omega.numpy()[0].astype(np.float64)
    mass = model.mass.numpy()[0][:, None].astype(np.float64)
    inertia = model.inertia.numpy()[0][:, None].astype(np.float64)
    speed_scale = (mass * np.abs(v)).sum()
    assert speed_scale > 0  # it is moving
    assert np.abs((mass * v).sum(axis=0)).max() < 1e-4 * speed_scale
    centre = (mass * x).sum(axis=0) / mass.sum()
    spin = (np.cross(x - centre, mass * v) + inertia * w).sum(axis=0)
    assert np.abs(spin).max() < 1e-4 * speed_scale * 0.035


def test_batch_equals_each_sheet_alone(small_batch):
    idx, result = small_batch
    for name in ("asym", "none"):
        alone = simulate(result.patterns[idx[name]], spec=SMALL)
        assert alone.steps[0] == result.steps[idx[name]]
        np.testing.assert_allclose(alone.heights[0], result.heights[idx[name]], atol=1e-9, equal_nan=True)


def test_same_input_same_output_on_cpu(small_batch):
    idx, result = small_batch
    again = simulate(result.patterns[idx["asym"]], spec=SMALL)
    np.testing.assert_array_equal(again.heights[0], result.heights[idx["asym"]])


def test_sheets_in_a_batch_can_have_their_own_materials():
    from sim import SheetSpec
    soft = SheetSpec(diameter_voxels=25, fiber_modulus_pa=2.0e5)
    pattern = FiberPattern(top=((0, 12, 24, 12),))
    result = simulate([pattern, pattern], spec=[SMALL, soft])
    assert result.converged.all()
    stiff_relief, soft_relief = (np.nanmax(t) - np.nanmin(t) for t in result.top)
    assert soft_relief < 0.8 * stiff_relief


def test_divergence_is_detected_and_reported():
    unstable = RelaxConfig(method="damped", damping=0.0, dt_start=6.0, dt_max=6.0, max_steps=2000, ramp_steps=50)
    result = simulate(FiberPattern(top=((0, 12, 24, 12),)), spec=SMALL, config=unstable)
    assert result.diverged.all() and not result.converged.any()
    assert np.isnan(result.heights).all()


def test_step_cap_is_reported_as_not_converged():
    capped = RelaxConfig(max_steps=60, ramp_steps=20, check_every=20)
    result = simulate(FiberPattern(top=((0, 12, 24, 12),)), spec=SMALL, config=capped)
    assert not result.converged.any() and not result.diverged.any()
    assert result.steps[0] == 60
    with pytest.raises(Exception, match="not settled"):
        simulate(FiberPattern(top=((0, 12, 24, 12),)), spec=SMALL, config=capped, check=True)
