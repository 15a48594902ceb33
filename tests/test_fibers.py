"""Fiber rasterization, the fiber JSON form and its validation."""

import json

import numpy as np
import pytest

from sim import DesignError, FiberPattern, bresenham, hand_saddle, load_designs, material_map

from .conftest import reference


@pytest.mark.parametrize("line", [(0, 0, 7, 3), (7, 3, 0, 0), (2, 9, 4, 0), (4, 0, 2, 9), (5, 5, 5, 5),
                                  (0, 4, 9, 4), (3, 0, 3, 8), (0, 0, 6, 6), (6, 0, 0, 6)])
def test_bresenham_is_an_8_connected_line_with_both_endpoints(line):
    x0, y0, x1, y1 = line
    pts = bresenham(*line)
    assert pts[0] == (x0, y0) and pts[-1] == (x1, y1)
    assert len(pts) == max(abs(x1 - x0), abs(y1 - y0)) + 1
    steps = np.abs(np.diff(np.array(pts), axis=0))
    assert (steps.max(axis=1) == 1).all()
    # Every point lies within half a pixel of the ideal line (measured across the major axis).
    if (x0, y0) != (x1, y1):
        for x, y in pts:
            if abs(x1 - x0) >= abs(y1 - y0):
                assert abs(y - (y0 + (y1 - y0) * (x - x0) / (x1 - x0))) <= 0.5 + 1e-9
            else:
                assert abs(x - (x0 + (x1 - x0) * (y - y0) / (y1 - y0))) <= 0.5 + 1e-9


@pytest.mark.parametrize("name, n, run", [("hand_saddle", 50, "hand_saddle"), ("hand_saddle", 25, "hand_saddle_d25"),
                                          ("no_fibers", 50, "no_fibers")])
def test_rasterization_matches_voxelyze_material_maps(name, n, run):
    from sim.fibers import resolve

    ours = material_map(resolve(name, n), n)
    assert (ours == reference(run, "material")).all()


def test_hand_saddle_is_the_papers_design():
    p = hand_saddle(50)
    assert p.top == ((0, 12, 49, 12), (0, 25, 49, 25), (0, 37, 49, 37))
    assert p.bottom == ((12, 0, 12, 49), (25, 0, 25, 49), (37, 0, 37, 49))
    assert p.mask("top").sum() == 138 and p.mask("bottom").sum() == 138


def test_json_round_trip_and_fiber_reference_file():
    from .conftest import REFERENCE

    p = hand_saddle(50)
    assert FiberPattern.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    for run, n in (("hand_saddle", 50), ("hand_saddle_d25", 25)):
        ref = json.loads((REFERENCE / "fibers.json").read_text())[run]
        assert [list(f) for f in hand_saddle(n).top] == ref["top_face_fibers_x0y0x1y1"]
        assert [list(f) for f in hand_saddle(n).bottom] == ref["bottom_face_fibers_x0y0x1y1"]


@pytest.mark.parametrize("design, message", [
    ({"top": [[0, 0, 50, 3]]}, r"top fiber 0 \[0, 0, 50, 3\]: endpoint \[50, 3\] is off the 50x50 grid"),
    ({"top": [[0, 0, -1, 3]]}, "off the 50x50 grid"),
    ({"bottom": [[1, 2, 3, 4], [1, 2.5, 3, 4]]}, r"bottom fiber 1: coordinate 2.5 is not an integer"),
    ({"bottom": [[1, float("nan"), 3, 4]]}, "bottom fiber 0: coordinate nan is not finite"),
    ({"top": [[1, 2, 3]]}, r"top fiber 0: a fiber is \[x0, y0, x1, y1\]"),
    ({"top": [[1, 2, 3, 4, 5]]}, "top fiber 0: a fiber is"),
    ({"top": [["a", 2, 3, 4]]}, "top fiber 0: coordinate 'a' is not a number"),
    ({"top": [[True, 2, 3, 4]]}, "is not a number"),
    ({"middle": []}, "unknown key"),
    ({"top": "0 0 1 1"}, "'top' must be a list"),
    ([1, 2], "a design is a dict"),
])
def test_bad_designs_get_a_clear_error_naming_the_fiber(design, message):
    with pytest.raises(DesignError, match=message):
        FiberPattern.from_dict(design)


def test_load_designs_accepts_one_or_many_and_reports_bad_files(tmp_path):
    one = tmp_path / "one.json"
    one.write_text(json.dumps(hand_saddle().to_dict()))
    assert load_designs(one) == [hand_saddle()]
    many = tmp_path / "many.json"
    many.write_text(json.dumps([hand_saddle().to_dict(), {"top": [], "bottom": []}]))
    assert len(load_designs(many)) == 2
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(DesignError, match="not valid JSON"):
        load_designs(broken)
    with pytest.raises(DesignError, match="no such file"):
        load_designs(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([hand_saddle().to_dict(), {"top": [[0, 0, 99, 0]]}]))
    with pytest.raises(DesignError, match="bad.json design 1: top fiber 0"):
        load_designs(bad)


def test_mirror_and_swap():
    p = FiberPattern(top=((1, 2, 10, 20),), bottom=((0, 0, 49, 49),))
    assert p.mirrored_x(50) == FiberPattern(top=((48, 2, 39, 20),), bottom=((49, 0, 0, 49),))
    assert p.swapped() == FiberPattern(top=p.bottom, bottom=p.top)
    assert (p.mirrored_x(50).mask("top") == p.mask("top")[::-1]).all()


def test_fibers_outside_the_disc_are_clipped():
    corner = FiberPattern(top=((0, 0, 3, 0),))  # all four points lie outside the disc
    assert corner.mask("top").sum() == 0
    assert (material_map(corner, 50)[2] != 3).all()


def test_a_design_file_knows_its_sheet(tmp_path):
    from sim import SheetSpec
    from sim.designs import read_design_file

    one = tmp_path / "design.json"  # as `fibersheet design --out` writes it
    one.write_text(json.dumps({**hand_saddle(25).to_dict(), "error": 0.1, "sheet": SheetSpec(diameter_voxels=25)
                               .to_dict()}))
    found = read_design_file(one)
    assert found.recorded and found.sheet.diameter_voxels == 25 and found.designs == [hand_saddle(25)]
    assert read_design_file(one, {"active_growth": 0.3}, 25).sheet == SheetSpec(diameter_voxels=25)
    with pytest.raises(DesignError, match="active_growth 0.2 \\(the design's: 0.3\\)"):
        read_design_file(one, {"active_growth": 0.2})
    with pytest.raises(DesignError, match="made for a 25-voxel sheet .* diameter 50 contradicts it"):
        read_design_file(one, diameter=50)
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(hand_saddle(25).to_dict()))
    found = read_design_file(bare)
    assert not found.recorded and found.sheet == SheetSpec() and "does not say" in found.source
    assert read_design_file(bare, diameter=25).sheet.diameter_voxels == 25
    with pytest.raises(DesignError, match="is a folder"):
        read_design_file(tmp_path)


def test_figures_clip_fibers_share_one_scale_and_say_which_face_is_which(tmp_path):
    import matplotlib.pyplot as plt

    from sim import SheetSpec, simulate
    from sim.plot import draw_fibers, heights_figure

    n = 15
    corner_to_corner = FiberPattern(top=((0, 0, 14, 14), (0, 0, 1, 0)), bottom=((0, 7, 14, 7),))
    fig, ax = plt.subplots()
    draw_fibers(ax, corner_to_corner, n)
    lines = ax.get_lines()
    assert len(lines) == 2  # the corner fiber (0,0)-(1,0) misses the disc and is not drawn
    for line in lines:
        r = np.hypot(line.get_xdata() - 7, line.get_ydata() - 7)
        assert r.max() <= n / 2 + 1e-9  # never past the disc's edge
    plt.close(fig)
    result = simulate([hand_saddle(n), FiberPattern()], spec=SheetSpec(diameter_voxels=n))
    fig = heights_figure([result.top[0], result.top[1], np.full((n, n), np.nan)], ["saddle", "flat", "diverged"],
                         [hand_saddle(n), FiberPattern(), FiberPattern()])
    panels = [a for a in fig.axes if a.images]
    clims = {a.images[0].get_clim() for a in panels}
    assert len(clims) == 1  # one scale for the batch: the flat sheet is not saturated on its own
    lo, hi = clims.pop()
    assert lo == -hi and hi == pytest.approx(1e3 * np.nanmax(np.abs(result.top[0])))
    legend = [t.get_text() for t in panels[0].get_legend().get_texts()]
    assert legend == ["top fibers", "bottom fibers"]
    fig.canvas.draw()
    for a in panels:
        assert all(float(t).is_integer() for t in a.get_xticks()) and all(float(t).is_integer() for t in a.get_yticks())
    plt.close(fig)


def test_fiber_warnings_name_a_spare_fiber_off_the_disc_as_such():
    from sim.fibers import fiber_warnings

    # The optimizers leave a spare fiber at the grid's corner point, off the disc: it changes nothing, and the
    # warning says so rather than calling it a one-voxel fiber; a one-voxel fiber on the disc is one.
    design = FiberPattern(top=((0, 0, 0, 0), (7, 7, 7, 7), (0, 3, 14, 3)), bottom=())
    lines = fiber_warnings(design, 15, first=1)
    assert lines == ["top fiber 1 [0, 0, 0, 0] misses the 15-voxel disc and changes nothing",
                     "top fiber 2 [7, 7, 7, 7] has zero length: a single voxel, not a fiber"]
