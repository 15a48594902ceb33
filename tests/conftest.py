import os
from pathlib import Path

import numpy as np
import pytest

from hardware.capture import CameraError, load_sdk
from sim import SheetSpec, hand_saddle, simulate
from sim.fibers import FiberPattern

# The Voxelyze reference shapes the tests use are kept in the repository (tests/data/voxelyze/README.md says
# where they come from); FIBERSHEET_REFERENCE points the tests at another copy.
REFERENCE = Path(os.environ.get("FIBERSHEET_REFERENCE", Path(__file__).resolve().parent / "data" / "voxelyze"))
SMALL = SheetSpec(diameter_voxels=25)

# An asymmetric design on the 25 grid: two diagonal fibers on top, one axis and one steep fiber below.
ASYMMETRIC = FiberPattern(top=((2, 3, 20, 18), (5, 21, 16, 1)), bottom=((0, 12, 24, 12), (10, 1, 11, 23)))


def reference(name: str, kind: str = "aligned") -> np.ndarray:
    """A Voxelyze reference array; it ships with the tests, so a missing one is a failure, never a skip."""
    path = REFERENCE / f"{name}_{kind}.npy"
    if not path.exists():
        override = os.environ.get("FIBERSHEET_REFERENCE")
        where = f" (FIBERSHEET_REFERENCE={override})" if override else ""
        pytest.fail(f"Voxelyze reference {path} is missing{where}")
    return np.load(path)


@pytest.fixture(scope="session")
def small_batch():
    """One batched run on the 25 grid shared by the invariant tests: hand saddle, its mirror, its swap,
    no fibers, and an asymmetric design with its mirror and swap."""
    saddle = hand_saddle(25)
    designs = {
        "saddle": saddle,
        "saddle_swapped": saddle.swapped(),
        "none": FiberPattern(),
        "asym": ASYMMETRIC,
        "asym_mirrored": ASYMMETRIC.mirrored_x(25),
        "asym_swapped": ASYMMETRIC.swapped(),
    }
    result = simulate(list(designs.values()), spec=SMALL)
    return {name: k for k, name in enumerate(designs)}, result


@pytest.fixture(scope="session")
def full_saddle():
    """The paper's full 50-voxel sheet with the hand design."""
    return simulate(hand_saddle(50))


def pytest_collection_modifyitems(config, items):
    """Without a working RealSense SDK (no hardware extra, or no libusb on the system) the tests that need it
    are skipped, all under one reason that says how to fix it. CI installs libusb: there nothing is skipped,
    and the ``rs`` fixture fails instead."""
    needs_sdk = [item for item in items if "rs" in getattr(item, "fixturenames", ())]
    if not needs_sdk or os.environ.get("CI"):
        return
    try:
        load_sdk()
    except CameraError as exc:
        # A skip marker (not a skip inside the fixture) lets pytest fold these into one summary line.
        for item in needs_sdk:
            item.add_marker(pytest.mark.skip(reason=str(exc)))


@pytest.fixture(scope="session")
def rs():
    """The pyrealsense2 module, for the tests that drive the real SDK."""
    try:
        return load_sdk()
    except CameraError as exc:
        pytest.fail(f"CI must run every hardware test: {exc}")
