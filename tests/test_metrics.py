"""The paper's error measures and the target shapes."""

import numpy as np
import pytest

from sim import SheetSpec, disc_mask, marker_blocks
from sim.metrics import hausdorff_distance, marker_heights, simulation_error, transfer_error
from sim.targets import TargetError, from_function, load_target, monkey_saddle, validate


def disc(n, value):
    return np.where(disc_mask(n), value, np.nan)


def test_simulation_error_is_eq1():
    n = 25
    t = disc(n, 2.0)
    s = disc(n, 2.5)
    assert simulation_error(s, t) == pytest.approx(0.25)
    assert simulation_error(s, t, u=disc(n, 1.0)) == pytest.approx(0.5)
    batch = np.stack([s, t])
    np.testing.assert_allclose(simulation_error(batch, t), [0.25, 0.0])


def test_plane_alignment_ignores_a_user_targets_offset_and_tilt():
    n = 25
    x, y = (np.meshgrid(np.arange(n), np.arange(n), indexing="ij") - np.float64(12)) / 12
    sheet = disc(n, 0.0) + 4e-3 * x * y - 1e-3 * x**2
    other = disc(n, 0.0) + 3e-3 * x * y
    for target in (sheet - 1.84e-3, sheet + 2e-3 + 1e-3 * x - 5e-4 * y):
        # The literal Eq. 1 charges the offset as if it were shape; aligned, the same shape scores 0.
        assert simulation_error(sheet, target) > 0.5
        assert simulation_error(sheet, target, align="plane") == pytest.approx(0.0, abs=1e-9)
        # Any plane added to the target leaves the aligned error of another shape where it was.
        assert simulation_error(other, target, align="plane") == pytest.approx(
            simulation_error(other, sheet, align="plane"), rel=1e-9)
    batch = np.stack([sheet, other, sheet + 7e-3])
    aligned = simulation_error(batch, sheet - 1e-3 * y, align="plane")
    assert aligned.shape == (3,) and aligned[0] == pytest.approx(0) and aligned[2] == pytest.approx(0)
    assert aligned[1] == pytest.approx(simulation_error(other, sheet, align="plane"))
    with pytest.raises(ValueError, match="target is a plane"):
        simulation_error(sheet, disc(n, 0.0) + 1e-3 + 2e-3 * x, align="plane")
    with pytest.raises(ValueError, match="align must be"):
        simulation_error(sheet, sheet, align="tilt")


def test_the_literal_eq1_still_gives_the_papers_saddle_numbers(small_batch):
    # The paper's targets keep Eq. 1 as written: the hand design scores 0 % on its own shape, and the
    # sheet without fibers scores sum|flat - saddle| / sum|saddle|, offset included.
    from sim.targets import saddle

    idx, result = small_batch
    target = saddle(SheetSpec(diameter_voxels=25))
    flat = result.top[idx["none"]]
    inside = np.isfinite(target)
    assert simulation_error(result.top[idx["saddle"]], target) == pytest.approx(0.0, abs=1e-12)
    assert simulation_error(flat, target) == pytest.approx(
        np.abs(flat - target)[inside].sum() / np.abs(target)[inside].sum(), rel=1e-12)


def test_simulation_error_rejects_bad_shapes_and_flat_targets():
    with pytest.raises(ValueError, match="shapes differ"):
        simulation_error(np.zeros((25, 25)), np.ones((50, 50)))
    with pytest.raises(ValueError, match="zero denominator"):
        simulation_error(disc(25, 1.0), disc(25, 0.0))


def test_marker_layout_is_20_spread_blocks_inside_the_disc():
    for n in (25, 50):
        blocks = marker_blocks(n)
        assert blocks.shape == (20, 4, 2)
        assert disc_mask(n)[blocks[..., 0], blocks[..., 1]].all()
        assert len({tuple(map(tuple, b)) for b in blocks}) == 20
        centres = blocks.mean(axis=1)
        gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) + np.eye(20) * 1e9
        assert gaps.min() > 0.2 * n / 2  # spread out, not clumped
        block = blocks[0]
        assert np.ptp(block[:, 0]) == 1 and np.ptp(block[:, 1]) == 1  # a 2x2 block


def test_transfer_error_is_eq2():
    n = 50
    s = disc(n, 0.0)
    blocks = marker_blocks(n)
    s[blocks[:, :, 0], blocks[:, :, 1]] = np.arange(20)[:, None] * 1e-3 + 1e-3
    r = marker_heights(s)
    assert transfer_error(s, r) == 0.0
    r2 = r * 1.1
    assert transfer_error(s, r2) == pytest.approx(np.abs(r - r2).sum() / np.abs(r2).sum())
    with pytest.raises(ValueError, match="need 20 measured"):
        transfer_error(s, r[:5])


def test_hausdorff_distance_is_eq3():
    a = np.zeros((50, 50), bool)
    b = np.zeros((50, 50), bool)
    a[10, 10:20] = True
    b[13, 10:24] = True
    assert hausdorff_distance(a, a) == 0.0
    assert hausdorff_distance(a, b) == pytest.approx(5.0)  # (13, 23) is 3 rows and 4 columns from (10, 19)
    with pytest.raises(ValueError, match="empty"):
        hausdorff_distance(a, np.zeros((50, 50), bool))


def test_monkey_saddle_spans_the_saddle_range(monkeypatch):
    import sim.targets as targets

    fake = disc(25, 0.0)
    fake[disc_mask(25)] = np.linspace(-0.009, 0.009, disc_mask(25).sum())
    monkeypatch.setattr(targets, "saddle", lambda *a, **k: fake)
    m = monkey_saddle(SheetSpec(diameter_voxels=25))
    assert np.nanmin(m) == pytest.approx(-0.009) and np.nanmax(m) == pytest.approx(0.009)
    x = (np.arange(25) - 12) / 12.0
    # Odd in x, even in y: f(-x, y) = -f(x, y), f(x, -y) = f(x, y), around the normalized mid-value.
    mid = 0.5 * (np.nanmin(m) + np.nanmax(m))
    np.testing.assert_allclose(m[::-1, :] - mid, -(m - mid), atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(m[:, ::-1], m, atol=1e-12, equal_nan=True)
    assert x[0] == -1 and x[-1] == 1


def test_targets_are_validated(tmp_path):
    spec = SheetSpec(diameter_voxels=25)
    with pytest.raises(TargetError, match="unknown target 'sadle'"):
        load_target("sadle", spec)
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((10, 10)))
    with pytest.raises(TargetError, match=r"shape \(10, 10\), expected \(25, 25\)"):
        load_target(str(wrong), spec)
    holes = np.zeros((25, 25))
    holes[12, 12] = np.nan
    with pytest.raises(TargetError, match="non-finite height.*i=12, j=12"):
        validate(holes, spec)
    corrupt = tmp_path / "corrupt.npy"
    corrupt.write_bytes(b"not an array")
    with pytest.raises(TargetError, match="not a readable .npy"):
        load_target(str(corrupt), spec)
    with pytest.raises(TargetError, match="no such file"):
        load_target(str(tmp_path / "none.npy"), spec)
    words = tmp_path / "words.npy"
    np.save(words, np.array(["a", "b"]))
    with pytest.raises(TargetError, match="words.npy: not an array of heights"):
        load_target(str(words), spec)
    ok = tmp_path / "ok.npy"
    np.save(ok, np.full((25, 25), 1e-3))
    loaded = load_target(str(ok), spec)
    assert np.isnan(loaded[0, 0]) and loaded[12, 12] == 1e-3
    f = from_function(lambda x, y: 0.01 * x * y, spec)
    assert np.nanmax(f) == pytest.approx(0.005, rel=0.1)  # x y peaks at x = y = 1/sqrt(2) on the disc
    with pytest.raises(TargetError, match="constant"):
        from_function(lambda x, y: 0 * x, spec, normalize_to=(0, 1))
