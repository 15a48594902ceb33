"""The mask net (``optim.masks``): inputs that commute with the grid's symmetries, a decode that recovers a
design from its fiber maps, a net that learns demonstrated designs, exact resume, and clear errors.
15-voxel sheets."""

import hashlib
import json
import shutil
from inspect import signature

import numpy as np
import pytest
import torch

from optim.evaluate import genome_to_pattern
from optim.imitation import canonical, symmetries
from optim.inverse import RESTARTS, SWAPS, MaskStarts, default_decodes
from optim.masks import (
    Features,
    MaskConfig,
    _cells,
    decode,
    ensemble,
    fields,
    fit_default,
    highest,
    line_catalog,
    load_masks,
    scales,
    train_masks,
)
from optim.memetic import design_key
from optim.moves import inert_fiber
from optim.policy import one_torch_thread
from optim.report import protocol_gaps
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


def face_score(face, weight, n):
    """What a decode maximises on one face: the weight of the voxels its fibers cover."""
    covered = np.zeros(n * n, bool)
    for f in face:
        covered |= fiber_mask(f, n).ravel()
    return weight[covered].sum()


def test_the_fit_takes_a_decode_off_the_catalogs_lattice_and_never_covers_the_map_worse():
    # On the paper's sheet the catalog's endpoints lie on a lattice 2.45 voxels apart: a fiber between
    # other points comes out only nearly, and the fit finds it exactly.
    n = 50
    catalog, inert = line_catalog(n), inert_fiber(n)
    for fiber in ((3, 7, 44, 30), (10, 13, 40, 22)):
        prob = np.zeros((2, n * n))
        prob[0] = fiber_mask(fiber, n).ravel()
        plain = decode(prob, 3, catalog, 0.5, inert)
        fitted = decode(prob, 3, catalog, 0.5, inert, fit=True)
        assert design_key(plain, n) != design_key(np.array([[fiber, inert, inert], [inert] * 3]), n)
        np.testing.assert_array_equal(fitted, [[fiber, inert, inert], [inert] * 3])  # the rest left inert
    rng = np.random.default_rng(3)
    for _ in range(3):
        prob = rng.random((2, n * n)) ** 4  # scattered, like a net unsure of the design
        plain = decode(prob, 5, catalog, 0.3, inert)
        fitted = decode(prob, 5, catalog, 0.3, inert, fit=True)
        for face in range(2):
            assert face_score(fitted[face], prob[face] - 0.3, n) >= face_score(plain[face], prob[face] - 0.3, n)
    # The catalog of a small grid holds every line, so there the decode of a design's maps is exact already.
    genome = np.array([[[2, 4, 12, 4], [7, 1, 7, 13], [0, 0, 14, 14]], [[1, 9, 13, 9], [4, 2, 4, 12], [0, 0, 0, 0]]])
    prob = canonical(genome[None], N)[1][0].any(axis=1).astype(float)
    got = decode(prob, 3, line_catalog(N), 0.5, inert_fiber(N), fit=True)
    assert design_key(got, N) == design_key(genome, N)
    # Unless told, only a coarse lattice's decodes are fitted: the paper's sheet's, not the 25-voxel one's.
    assert fit_default(50) and not fit_default(25) and not fit_default(N)


def test_swaps_take_a_decode_of_a_designs_own_map_nearer_the_design_than_the_fit_does():
    # From a design's exact map the greedy decode and the fit's climb still join or split fibers on the
    # paper's sheet; the swaps replace such a fiber by a climbed catalog line wherever that covers more.
    n, k = 50, 5
    catalog, inert = line_catalog(n), inert_fiber(n)
    genomes = np.random.default_rng(90210).integers(0, n, size=(4, 2, k, 4))  # the paper's uniform draw
    maps = canonical(genomes, n)[1].any(axis=2)
    overlap = {"fit": [], "swaps": []}
    for truth in maps:
        prob = truth.astype(float)
        fitted = decode(prob, k, catalog, 0.5, inert, fit=True)
        swapped = decode(prob, k, catalog, 0.5, inert, fit=True, swaps=8)
        for face in range(2):
            assert face_score(swapped[face], prob[face] - 0.5, n) >= face_score(fitted[face], prob[face] - 0.5, n)
        for name, got in (("fit", fitted), ("swaps", swapped)):
            cover = canonical(got[None], n)[1][0].any(axis=1)
            overlap[name].append((cover & truth).sum() / (cover | truth).sum())
    assert np.mean(overlap["swaps"]) > np.mean(overlap["fit"]) + 0.02, overlap
    np.testing.assert_array_equal(decode(maps[0].astype(float), k, catalog, 0.5, inert, fit=True, swaps=0),
                                  decode(maps[0].astype(float), k, catalog, 0.5, inert, fit=True))


def test_the_swaps_shortcuts_agree_with_a_full_sort_and_the_fibers_own_masks():
    # The swaps rank the whole catalog and rasterize tens of thousands of lines a decode; their shortcuts
    # must pick what a stable sort would, ties in index order, and the voxels fiber_mask draws.
    rng = np.random.default_rng(5)
    for trial in range(300):
        scores = rng.integers(0, 4, rng.integers(1, 40)).astype(float) if trial % 2 else rng.random(30)
        count = int(rng.integers(1, 12))
        np.testing.assert_array_equal(highest(scores, count), np.argsort(-scores, kind="stable")[:count])
    for fiber in rng.integers(0, 50, size=(200, 4)):
        fiber = tuple(int(v) for v in fiber)
        np.testing.assert_array_equal(_cells(fiber, 50), np.flatnonzero(fiber_mask(fiber, 50)))


def test_a_start_on_the_papers_sheet_fits_its_decodes_unless_told(tmp_path):
    # The wiring alone, so an untrained net on made-up shapes (simulating 50-voxel sheets costs seconds each).
    n = 50
    tops = smooth_tops(2, n)
    genomes = np.array([[[[3, 7, 44, 30]] * 2, [[10, 13, 40, 22]] * 2]] * 2)
    path = tmp_path / "masks_seed0.pt"
    with one_torch_thread():
        designer = train_masks(tops, genomes, MaskConfig(epochs=0, width=4, validation=0.0), seed=0,
                               checkpoint=path, progress=False)
    # The maps of one fiber off the catalog's lattice, as a sure net would give them.
    sure = np.zeros((1, 2, n * n))
    sure[0, 0] = fiber_mask((3, 7, 44, 30), n).ravel()
    starts, plain = MaskStarts(path, 1, 0, restarts=0), MaskStarts(path, 1, 0, restarts=0, fit_lines=False)
    for s in (starts, plain, designer):
        (s if s is designer else s.designer).maps = lambda targets: np.broadcast_to(sure, (8, *sure.shape))
    assert starts.to_dict()["fit_lines"] is True and plain.to_dict()["fit_lines"] is False
    # The fitted decodes are swapped unless told; the swaps act on fitted decodes alone.
    assert starts.to_dict()["swaps"] == SWAPS > 0 and plain.to_dict()["swaps"] == 0
    assert starts(tops[0])[0, 0, 0].tolist() == [3, 7, 44, 30]
    assert plain(tops[0])[0, 0, 0].tolist() != [3, 7, 44, 30]
    asked, designs = [], designer.designs
    designer.designs = lambda *a, **kw: asked.append(signature(designs).bind(*a, **kw).arguments) or designs(*a, **kw)
    starts.__dict__["designer"] = designer  # the cached net, so that the call it makes is seen
    np.testing.assert_array_equal(starts(tops[0]), designs(tops[0], 1, 0, fit=True, swaps=SWAPS))
    np.testing.assert_array_equal(plain(tops[0]), designs(tops[0], 1, 0, fit=False))
    off = MaskStarts(path, 1, 0, restarts=0, swaps=0)
    off.__dict__["designer"] = designer
    np.testing.assert_array_equal(off(tops[0]), designs(tops[0], 1, 0, fit=True))
    assert [a["swaps"] for a in asked] == [SWAPS, 0] and off.to_dict()["swaps"] == 0


@pytest.fixture(scope="module")
def demos():
    """Two designs of 2 + 2 fibers and their simulated shapes."""
    genomes = np.array([[[[2, 4, 12, 4], [0, 0, 14, 14]], [[9, 1, 9, 13], [4, 2, 4, 12]]],
                        [[[3, 10, 13, 10], [7, 0, 7, 14]], [[0, 0, 0, 0], [1, 6, 13, 6]]]])
    result = simulate([genome_to_pattern(g) for g in genomes], spec=TINY)
    assert result.converged.all()
    return result.top.astype(np.float32), genomes


@pytest.fixture(scope="module")
def learned(demos, tmp_path_factory):
    """A net trained on the two demonstrations until it knows them, and the file it was kept in."""
    tops, genomes = demos
    # At 3e-3 Adam's loss spiked in the last epochs on one CPU (0.11 at the end after 0.00 at epoch 600);
    # at 2e-3 seeds 0-3 all end under 2 % of the first epoch's loss there.
    config = MaskConfig(epochs=800, batch=2, width=32, validation=0.0, learning_rate=2e-3)
    path = tmp_path_factory.mktemp("learned") / "masks_seed0.pt"
    with one_torch_thread():  # tiny convolutions: a second thread only costs
        return train_masks(tops, genomes, config, seed=0, checkpoint=path, progress=False), path


def test_the_net_learns_the_demonstrated_designs_from_their_shapes(demos, learned):
    tops, genomes = demos
    designer = learned[0]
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


def test_the_map_is_the_mean_of_the_symmetric_images_maps_each_mapped_back(demos):
    tops, genomes = demos
    designer = train_masks(tops, genomes, MaskConfig(epochs=0, width=8), seed=3, progress=False)
    src, _ = symmetries(N)
    target = smooth_tops(1)[0]
    maps, mean = designer.maps(target[None])[:, 0], designer.probabilities(target[None])[0]
    np.testing.assert_allclose(mean, maps.mean(0))
    np.testing.assert_array_equal(designer.probabilities(target[None], symmetric=False)[0], maps[0])
    # An untrained net is not equivariant, so the 8 maps differ; each, taken to its image's grid, is the
    # net's own map of that image, and the mean map of an image is the image of the mean map.
    assert np.abs(maps - maps[0]).max() > 1e-4
    for s in range(8):
        image = target.ravel()[src[s]].reshape(N, N)
        np.testing.assert_allclose(maps[s][:, src[s]], designer.maps(image[None])[0, 0], atol=1e-5)
        np.testing.assert_allclose(designer.probabilities(image[None])[0], mean[:, src[s]], atol=1e-5)
    # Past the thresholds' decodes come each image's own, designs that differ as wholes.
    catalog, inert = line_catalog(N), inert_fiber(N)
    got = designer.designs(target, 22, seed=0)
    np.testing.assert_array_equal(got[5], decode(maps[0], 2, catalog, 0.5, inert))
    np.testing.assert_array_equal(got[12], decode(maps[7], 2, catalog, 0.5, inert))
    np.testing.assert_array_equal(got[13], decode(maps[0], 2, catalog, 0.4, inert))
    np.testing.assert_array_equal(got[21], decode(maps[0], 2, catalog, 0.6, inert))
    np.testing.assert_array_equal(designer.designs(target, 7, seed=0), got[:7])


def test_an_ensemble_reads_every_nets_images_and_decodes_their_mean(demos, tmp_path):
    tops, genomes = demos
    paths = [tmp_path / f"masks_seed{s}.pt" for s in (3, 4)]
    a, b = (train_masks(tops, genomes, MaskConfig(epochs=0, width=8), seed=s, checkpoint=path, progress=False)
            for s, path in zip((3, 4), paths))
    target = smooth_tops(1, seed=2)
    both = ensemble([a, b])
    maps = both.maps(target)
    # Image-major: the s-th image's map of each net in turn, so the first two are the nets' own maps.
    for s in range(8):
        np.testing.assert_allclose(maps[2 * s], a.maps(target)[s], atol=1e-6)
        np.testing.assert_allclose(maps[2 * s + 1], b.maps(target)[s], atol=1e-6)
    assert np.abs(maps[0] - maps[1]).max() > 1e-4  # two untrained nets of other seeds differ
    np.testing.assert_allclose(both.probabilities(target), (a.probabilities(target) + b.probabilities(target)) / 2,
                               atol=1e-6)
    np.testing.assert_allclose(both.probabilities(target, symmetric=False), maps[:2].mean(0), atol=1e-6)
    catalog, inert = line_catalog(N), inert_fiber(N)
    got = both.designs(target[0], 8, seed=0)
    np.testing.assert_array_equal(got[0], decode(maps.mean(0)[0], 2, catalog, 0.5, inert))
    np.testing.assert_array_equal(got[6], decode(maps[1, 0], 2, catalog, 0.5, inert))  # the second net's own
    np.testing.assert_array_equal(ensemble([a]).designs(target[0], 8, seed=0), a.designs(target[0], 8, seed=0))
    # A search's start reads the nets from their files, and its record names every one.
    starts = MaskStarts(paths[0], 8, 0, restarts=0, also=(paths[1],))
    np.testing.assert_array_equal(starts(target[0]), got)
    record = starts.to_dict()
    assert record["also"] == [str(paths[1].resolve())]
    assert record["also_sha256"] == [hashlib.sha256(paths[1].read_bytes()).hexdigest()]
    assert "also" not in MaskStarts(paths[0], 8, 0).to_dict()
    other = train_masks(tops, genomes[:, :, :1], MaskConfig(epochs=0, width=8), seed=0, progress=False)
    with pytest.raises(ValueError, match="mask nets for different sheets"):
        ensemble([a, other])


def test_a_training_without_epochs_takes_its_steps_and_at_least_the_least_epochs():
    assert MaskConfig().epochs_for(1645) == 193  # 52 steps an epoch: 2,000 sheets on the 25-voxel sheet
    assert MaskConfig(batch=128).epochs_for(9151) == 139  # 10,000 sheets on the paper's sheet
    assert MaskConfig(batch=128).epochs_for(28_500) == 45
    assert MaskConfig(batch=128).epochs_for(45_000) == 30  # 352 steps an epoch reach the steps in 29
    assert MaskConfig().epochs_for(19) == 300  # a tiny set stops at the most epochs, not at 10,000 steps
    assert MaskConfig(epochs=5).epochs_for(10) == 5 and MaskConfig(epochs=0).epochs_for(10) == 0


def test_the_default_decodes_are_half_the_first_generation_at_most_24():
    # 8 of 16 at the quick settings and 24 of 48 on the paper's sheet (bench/NOTES.md); a larger generation
    # keeps 24, so the host's decoding stays small beside the simulation.
    assert [default_decodes(p) for p in (1, 2, 8, 16, 47, 48, 96, 400)] == [1, 1, 4, 8, 23, 24, 24, 24]


def test_bad_mask_settings_and_targets_are_a_clear_error(demos):
    with pytest.raises(ValueError, match="mask epochs must be a non-negative integer"):
        MaskConfig(epochs=-1)
    with pytest.raises(ValueError, match="mask epochs must be a non-negative integer"):
        MaskConfig(epochs=2.5)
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


def test_evolve_masks_starts_the_search_from_the_nets_decodes(demos, learned, tmp_path):
    from fibersheet.cli import main

    tops, genomes = demos
    target = tmp_path / "target.npy"
    np.save(target, tops[1])
    out = tmp_path / "run"
    base = ["evolve", "--diameter", "15", "--fibers-per-face", "2", "--target", str(target), "--trials", "1"]
    # The net knows the design that made this shape, so its first decode is that design: the first
    # generation (8 sheets, 4 of them decodes) makes the target's own shape and the run stops there.
    assert main([*base, "--masks", str(learned[1]), "--budget", "64", "--out", str(out)]) == 0
    assert json.loads((out / "status.json").read_text())["stopped"] == "exact"
    best = json.loads((out / "best.json").read_text())
    assert best["best_error"] < 1e-6 and best["evaluations"] == 8
    # Each start, the first or a restart led by more decodes, gets the whole patience.
    assert json.loads((out / "config.json").read_text())["search"]["patience_on"] == "restart"
    starts = json.loads((out / "config.json").read_text())["starts"]
    assert starts == {"masks": str(learned[1].resolve()), "decodes": 4, "seed": 0,
                      "sha256": hashlib.sha256(learned[1].read_bytes()).hexdigest(), "restarts": RESTARTS,
                      "fit_lines": False, "symmetric": True, "swaps": 0}
    # One draw gives the first generation's decodes, those of a start without restarts, and then the
    # restarts' further decodes: only new sheets, each at most once before the slots left repeat them.
    # A shape the net never saw, so that its noisy decodes differ (of its own shapes it decodes little else).
    mixed = 0.5 * (tops[0] + tops[1])
    first, later = MaskStarts(learned[1], 4, 0).designs(mixed)
    np.testing.assert_array_equal(first, MaskStarts(learned[1], 4, 0, restarts=0)(mixed))
    # Of its own shape, from its own map, it decodes nothing new: no designs for the restarts, which start
    # fresh. (The symmetric images' maps of a net trained on two shapes differ enough to name a new one.)
    assert MaskStarts(learned[1], 4, 0, symmetric=False).designs(tops[1])[1] is None
    assert later.shape == (RESTARTS, 4, 2, 2, 4)
    keys = [design_key(g, 15) for g in later.reshape(-1, 2, 2, 4)]
    assert not {design_key(g, 15) for g in first} & set(keys)
    new = list(dict.fromkeys(keys))
    assert keys == [new[i % len(new)] for i in range(len(keys))]
    # The report says how the run started.
    report = tmp_path / "report.md"
    assert main(["report", str(out), "--out", str(report)]) == 0
    assert "population 8, 1 generation (of 8 planned; stopped at an exact match of the target), started from 4 " \
           f"decodes of a mask net (and its first {RESTARTS} restarts from more)" in report.read_text()
    # On the paper's sheet the decodes are fitted and swapped, and the report says so (the run's record of
    # them, as a 50-voxel run writes it; simulating one costs minutes here).
    config = json.loads((out / "config.json").read_text())
    config["starts"]["swaps"] = SWAPS
    swapped = tmp_path / "swapped"
    shutil.copytree(out, swapped)
    (swapped / "config.json").write_text(json.dumps(config))
    assert main(["report", str(swapped), "--out", str(report)]) == 0
    assert f"decodes of a mask net (each fitted and swapped, {SWAPS} lines a fiber)" in report.read_text()
    paper_run = {"search": {"method": "memetic", "population": 48, "generations": 50, "trials": 3,
                            "fibers_per_face": 5}, "spec": SheetSpec(), "target": "saddle",
                 "starts": {"decodes": 12, "masks": "m.pt"}}
    assert "a first generation started from 12 decodes of the mask net m.pt (paper: random designs)" in \
        protocol_gaps(paper_run)
    # Without the net the same 8 sheets do not find it.
    assert main([*base, "--budget", "8", "--out", str(tmp_path / "plain")]) == 0
    assert json.loads((tmp_path / "plain" / "best.json").read_text())["best_error"] > 0.01
    assert json.loads((tmp_path / "plain" / "config.json").read_text())["search"]["patience_on"] == "trial"
    # A resume must name the same net and decodes.
    assert main([*base, "--masks", str(learned[1]), "--decodes", "2", "--budget", "64", "--out", str(out),
                 "--resume"]) == 2


def test_evolve_masks_bad_input_is_a_clear_error(learned, tmp_path, capsys):
    from fibersheet.cli import main

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a net")
    base = ["evolve", "--diameter", "15", "--fibers-per-face", "2", "--out", str(tmp_path / "r")]
    for args, message in ((["--masks", str(tmp_path / "none.pt")], "no such file"),
                          (["--masks", str(junk)], "not a mask net written by fibersheet masks"),
                          (["--masks", str(learned[1]), "--fibers-per-face", "3"], "places 2 fibers a face, not 3"),
                          (["--masks", str(learned[1]), "--diameter", "25"], "for the 15-voxel sheet, not 25"),
                          (["--masks", str(learned[1]), "--decodes", "0"], "--decodes must be 1 to the population"),
                          (["--masks", str(learned[1]), "--population", "8", "--decodes", "9"],
                           "--decodes must be 1 to the population (8)"),
                          (["--decodes", "3"], "--decodes needs --masks"),
                          (["--decode-swaps", "8"], "--decode-swaps needs --masks"),
                          (["--masks", str(learned[1]), "--decode-swaps", "-1"],
                           "--decode-swaps must be a count of catalog lines (0: none), got -1"),
                          (["--masks", str(learned[1]), "--method", "ga"], "apply to --method memetic only")):
        assert main([*base, *args]) == 2, args
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (args, err)
    assert not (tmp_path / "r").exists()


def test_masks_command_trains_a_net_and_resumes_from_its_demonstrations(tmp_path, capsys):
    from fibersheet.cli import main

    out = tmp_path / "masks"
    base = ["masks", "--diameter", "15", "--fibers-per-face", "2", "--sheets", "24", "--out", str(out)]
    assert main([*base, "--epochs", "1"]) == 0
    card = json.loads((out / "masks_seed0.card.json").read_text())
    assert card["epochs"] == 1 and card["fibers_per_face"] == 2 and card["sheet"]["diameter_voxels"] == 15
    assert 2 <= card["demonstrations"]["kept"] <= 24 and (out / "tb").is_dir()
    demos_written = (out / "demos_seed0.npz").stat().st_mtime_ns
    assert main([*base, "--epochs", "1"]) == 2 and "pass --resume" in capsys.readouterr().err
    assert main([*base, "--epochs", "2", "--resume"]) == 0  # more epochs train on; the demonstrations are kept
    assert json.loads((out / "masks_seed0.card.json").read_text())["epochs"] == 2
    assert (out / "demos_seed0.npz").stat().st_mtime_ns == demos_written
    assert load_masks(out / "masks_seed0.pt").k == 2
    assert main([*base, "--sheets", "30", "--resume"]) == 2 and "different settings (sheets)" in capsys.readouterr().err


@pytest.fixture(scope="module")
def learned5(tmp_path_factory):
    """A net that knows two 5 + 5 designs of stepped fibers (compare's fiber count), its file, and the shape of
    the first as a target file."""
    genomes = np.array([
        [[[1, 3, 13, 6], [0, 10, 14, 12], [3, 0, 5, 14], [9, 1, 12, 13], [2, 7, 8, 1]],
         [[1, 11, 13, 8], [6, 0, 8, 14], [0, 5, 14, 3], [11, 2, 13, 12], [4, 13, 12, 9]]],
        [[[0, 4, 14, 4], [2, 12, 13, 9], [7, 0, 11, 14], [1, 1, 5, 13], [10, 2, 14, 8]],
         [[2, 2, 12, 12], [0, 9, 14, 11], [4, 14, 9, 0], [12, 1, 13, 14], [1, 6, 6, 0]]]])
    result = simulate([genome_to_pattern(g) for g in genomes], spec=TINY)
    assert result.converged.all()
    folder = tmp_path_factory.mktemp("learned5")
    config = MaskConfig(epochs=800, batch=2, width=32, validation=0.0, learning_rate=2e-3)
    with one_torch_thread():
        train_masks(result.top.astype(np.float32), genomes, config, seed=0, checkpoint=folder / "masks_seed0.pt",
                    progress=False)
    np.save(folder / "target.npy", result.top[0])
    return folder / "masks_seed0.pt", folder / "target.npy"


def test_compare_runs_the_memetic_search_from_the_nets_decodes_beside_it(learned5, tmp_path, capsys):
    from fibersheet.cli import main

    net, target = learned5
    out = tmp_path / "cmp"
    base = ["compare", "--quick", "--targets", str(target), "--seeds", "2", "--out", str(out)]
    # One generation of 24 sheets a seed: from the net's 12 decodes it holds the design behind the target, from
    # scratch it does not.
    assert main([*base, "--methods", "memetic,memetic-masks", "--masks", str(net)]) == 0
    rows = {r["method"]: r for r in json.loads((out / "compare.json").read_text())}
    assert rows["memetic-masks"]["mean_error"] < 1e-6 and rows["memetic"]["best_error"] > 0.01
    assert rows["memetic-masks"]["evaluations"] == rows["memetic"]["evaluations"] == 48
    cell = out / "target" / "memetic-masks"
    digest = hashlib.sha256(net.read_bytes()).hexdigest()
    assert json.loads((cell / "config.json").read_text())["starts"] == {"masks": str(net.resolve()), "decodes": 12,
                                                                         "seed": 0, "sha256": digest,
                                                                         "restarts": RESTARTS, "fit_lines": False,
                                                                         "symmetric": True, "swaps": 0}
    assert json.loads((out / "grid.json").read_text())["masks_sha256"] == digest
    assert "starts" not in json.loads((out / "target" / "memetic" / "config.json").read_text())
    assert json.loads((cell / "config.json").read_text())["search"]["patience_on"] == "restart"
    assert json.loads((out / "target" / "memetic" / "config.json").read_text())["search"]["patience_on"] == "trial"
    capsys.readouterr()
    # The folder keeps its net and decodes: a rerun with others is refused, and says which.
    assert main([*base, "--methods", "memetic,memetic-masks", "--masks", str(net), "--decodes", "4"]) == 2
    assert "decodes: None there, 4 asked" in capsys.readouterr().err
    # Nor may the net's file change under it, as a training that goes on rewrites it after every epoch.
    net2 = tmp_path / "net2.pt"
    shutil.copy(net, net2)
    again = [*base[:-1], str(tmp_path / "cmp2"), "--methods", "memetic-masks", "--masks", str(net2)]
    assert main(again) == 0
    saved = torch.load(net2, weights_only=False)
    saved["epoch"] += 1  # one more epoch's checkpoint: the same net for the decodes, another file
    torch.save(saved, net2)
    capsys.readouterr()
    assert main(again) == 2
    assert "masks_sha256" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--methods", "memetic-masks"], "method memetic-masks needs --masks FILE"),
    (["--methods", "memetic", "--masks", "NET"], "add memetic-masks to --methods"),
    (["--methods", "memetic", "--decodes", "3"], "--decodes needs --masks"),
    (["--methods", "memetic", "--decode-swaps", "8"], "--decode-swaps needs --masks"),
    (["--methods", "memetic-masks", "--masks", "NET", "--decode-swaps", "-2"],
     "--decode-swaps must be a count of catalog lines (0: none), got -2"),
    (["--methods", "memetic-masks", "--masks", "NET", "--targets", "saddle,monkey_saddle"],
     "memetic-masks on monkey_saddle: --masks NET places 5 fibers a face, not 7"),
    (["--methods", "memetic-masks", "--masks", "NET", "--diameter", "25"], "for the 15-voxel sheet, not 25"),
    (["--methods", "memetic-masks", "--masks", "NET", "--decodes", "25"], "--decodes must be 1 to the population (24)"),
    (["--methods", "memetic-masks", "--masks", "nothing.pt"], "no such file"),
])
def test_compare_with_a_mask_net_bad_input_is_a_clear_error(learned5, tmp_path, capsys, args, message):
    from fibersheet.cli import main

    net, _ = learned5
    args = [str(net) if a == "NET" else a for a in args]
    out = tmp_path / "cmp"
    targets = [] if "--targets" in args else ["--targets", "saddle"]
    assert main(["compare", "--quick", *targets, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message.replace("NET", str(net.resolve())) in err and "Traceback" not in err, err
    assert not out.exists()


def test_a_node_that_cannot_see_the_mask_net_says_so(learned5, tmp_path):
    from optim.grid import GridError, make_settings, open_grid, plan, run_cell

    net, target = learned5
    moved = tmp_path / "net.pt"
    shutil.copy(net, moved)
    settings = make_settings([str(target)], ["memetic-masks"], 24, 1, 10, TINY, masks=moved, per_seed=True)
    out = tmp_path / "cmp"
    settings = open_grid(out, settings)
    (cell,) = plan(out, settings)
    moved.unlink()  # as on a node whose storage does not hold it
    with pytest.raises(GridError, match="is not visible on .*: --masks must be a file on storage that every node"):
        run_cell(cell, settings, "cpu", progress=False, grid=out)
