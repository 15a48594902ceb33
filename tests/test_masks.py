"""The mask net (``optim.masks``): inputs that commute with the grid's symmetries, a decode that recovers a
design from its fiber maps, a net that learns demonstrated designs, exact resume, and clear errors.
15-voxel sheets."""

import numpy as np
import pytest
import torch

from optim.evaluate import genome_to_pattern
from optim.imitation import canonical, symmetries
from optim.masks import Features, MaskConfig, decode, fields, line_catalog, load_masks, scales, train_masks
from optim.memetic import design_key
from optim.moves import inert_fiber
from optim.policy import one_torch_thread
from sim import SheetSpec, simulate
from sim.fibers import fiber_mask
from sim.grid import disc_mask

TINY = SheetSpec(diameter_voxels=15)
N = TINY.diameter_voxels


def smooth_tops(m: int, n: int = N, seed: int = 0) -> np.ndarray:
    """Random smooth height maps (m, n, n) metres, NaN off the disc, without their own symmetry."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    c = rng.normal(size=(m, 6))
    tops = 0.01 * (c[:, :1, None] * x ** 2 + c[:, 1:2, None] * x * y + c[:, 2:3, None] * y ** 3
                   + c[:, 3:4, None] * x ** 2 * y + c[:, 4:5, None] * x + c[:, 5:6, None] * x * y ** 2)
    return np.where(disc_mask(n), tops, np.nan)


def test_the_inputs_of_a_shapes_image_are_the_image_of_its_inputs():
    # Training sees each demonstration in the 8 grid symmetries by moving its inputs, not by recomputing them:
    # the two must agree, the second derivatives near the rim included.
    tops = smooth_tops(4)
    base = fields(tops)
    feats = Features(base, scales(base, N), N, "cpu")
    src, _ = symmetries(N)
    for s in range(8):
        images = tops.reshape(4, -1)[:, src[s]].reshape(tops.shape)
        direct = Features(fields(images), scales(base, N), N, "cpu")(torch.arange(4), torch.zeros(4, dtype=torch.long))
        moved = feats(torch.arange(4), torch.full((4,), s))
        assert torch.allclose(direct, moved, atol=1e-5), s
    assert float(feats(torch.arange(4), torch.zeros(4, dtype=torch.long))[:, 1:4].abs().max()) > 0.1


def test_the_catalog_holds_every_fiber_and_the_decode_recovers_a_design_from_its_maps():
    fibers, masks = line_catalog(N)
    keys = {tuple(masks.indices[masks.indptr[i]:masks.indptr[i + 1]]) for i in range(len(fibers))}
    rng = np.random.default_rng(3)
    for fiber in rng.integers(0, N, size=(200, 4)):
        cells = tuple(np.flatnonzero(fiber_mask(fiber, N).ravel()))
        assert not cells or cells in keys
    assert len(keys) == len(fibers)  # one fiber for each distinct set of voxels
    # Larger grids get a lattice of endpoints and every row and column segment.
    big, big_masks = line_catalog(25)
    rows = {tuple(big_masks.indices[big_masks.indptr[i]:big_masks.indptr[i + 1]]) for i in range(len(big))}
    for line in range(25):
        for fiber in ((0, line, 24, line), (line, 3, line, 17)):
            cells = tuple(np.flatnonzero(fiber_mask(fiber, 25).ravel()))
            assert not cells or cells in rows
    genome = np.array([[[2, 4, 12, 4], [7, 1, 7, 13], [0, 0, 14, 14]], [[1, 9, 13, 9], [4, 2, 4, 12], [0, 0, 0, 0]]])
    _, fmasks = canonical(genome[None], N)
    prob = fmasks[0].any(axis=1).astype(float)  # the design's own maps: 1 on its fibers' voxels, 0 elsewhere
    got = decode(prob, 3, (fibers, masks), 0.5, inert_fiber(N))
    assert design_key(got, N) == design_key(genome, N)
    assert fiber_mask(got[1, 2], N).sum() == 0  # the face with two fibers gets an inert third


@pytest.fixture(scope="module")
def demos():
    """Two designs of 2 + 2 fibers and their simulated shapes."""
    genomes = np.array([[[[2, 4, 12, 4], [0, 0, 14, 14]], [[9, 1, 9, 13], [4, 2, 4, 12]]],
                        [[[3, 10, 13, 10], [7, 0, 7, 14]], [[0, 0, 0, 0], [1, 6, 13, 6]]]])
    result = simulate([genome_to_pattern(g) for g in genomes], spec=TINY)
    assert result.converged.all()
    return result.top.astype(np.float32), genomes


def test_the_net_learns_the_demonstrated_designs_from_their_shapes(demos):
    tops, genomes = demos
    # At 3e-3 Adam's loss spiked in the last epochs on one CPU (0.11 at the end after 0.00 at epoch 600);
    # at 2e-3 seeds 0-3 all end under 2 % of the first epoch's loss there.
    config = MaskConfig(epochs=800, batch=2, width=32, validation=0.0, learning_rate=2e-3)
    with one_torch_thread():  # tiny convolutions: a second thread only costs
        designer = train_masks(tops, genomes, config, seed=0, progress=False)
    losses = [row["train_loss"] for row in designer.info["epochs"]]
    assert losses[-1] < 0.05 * losses[0]
    # It decodes each shape into the design that made it.
    for top, genome in zip(tops, genomes):
        got = designer.designs(top, 3, seed=0)
        assert got.shape == (3, 2, 2, 4)
        assert design_key(got[0], N) == design_key(genome, N)
    np.testing.assert_array_equal(designer.designs(tops[0], 7, seed=1), designer.designs(tops[0], 7, seed=1))


def test_the_net_resumes_exactly_from_its_checkpoint(demos, tmp_path):
    tops, genomes = demos
    config = MaskConfig(epochs=3, batch=1, width=8, validation=0.0)
    whole = train_masks(tops, genomes, config, seed=1, progress=False)
    ckpt = tmp_path / "masks.pt"
    first = train_masks(tops, genomes, MaskConfig(epochs=1, batch=1, width=8, validation=0.0), seed=1,
                        checkpoint=ckpt, progress=False)
    assert len(first.info["epochs"]) == 1
    again = train_masks(tops, genomes, config, seed=1, checkpoint=ckpt, progress=False)
    a, b = whole.net.state_dict(), again.net.state_dict()
    assert all(torch.equal(a[key], b[key]) for key in a) and len(again.info["epochs"]) == 3
    # The checkpoint is also the designer: read back, it predicts as the net that wrote it.
    loaded = load_masks(ckpt)
    np.testing.assert_array_equal(loaded.probabilities(tops), whole.probabilities(tops))
    with pytest.raises(ValueError, match="another sheet, fiber count, demonstrations or settings"):
        train_masks(tops, genomes, MaskConfig(epochs=4, batch=1, width=16, validation=0.0), seed=1, checkpoint=ckpt,
                    progress=False)
    # A time limit ends the epochs early and keeps what they learnt: resumed without it, the net is the uncut one.
    ckpt.unlink()
    limited = train_masks(tops, genomes, MaskConfig(epochs=3, batch=1, width=8, validation=0.0, time_limit_s=1e-6),
                          seed=1, checkpoint=ckpt, progress=False)
    assert len(limited.info["epochs"]) == 1 and limited.info["time_limited"] and not whole.info["time_limited"]
    resumed = train_masks(tops, genomes, config, seed=1, checkpoint=ckpt, progress=False)
    c = resumed.net.state_dict()
    assert all(torch.equal(a[key], c[key]) for key in a)


def test_bad_mask_settings_and_targets_are_a_clear_error(demos):
    with pytest.raises(ValueError, match="mask epochs must be a non-negative integer"):
        MaskConfig(epochs=-1)
    with pytest.raises(ValueError, match="mask width"):
        MaskConfig(width=0)
    with pytest.raises(ValueError, match="mask time_limit_s must be a positive number"):
        MaskConfig(time_limit_s=-5)
    tops, genomes = demos
    designer = train_masks(tops, genomes, MaskConfig(epochs=0, width=8), seed=0, progress=False)
    with pytest.raises(ValueError, match="15x15 targets"):
        designer.designs(np.zeros((25, 25)), 2, seed=0)
    with pytest.raises(ValueError, match="at least 2 demonstrations"):
        train_masks(tops[:1], genomes[:1], MaskConfig(epochs=1), seed=0, progress=False)
