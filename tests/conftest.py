import os
from pathlib import Path

import numpy as np
import pytest

from sim import SheetSpec, hand_saddle, simulate
from sim.fibers import FiberPattern

# The Voxelyze reference shapes live in the shared folder beside the checkout.
REFERENCE = Path(os.environ.get("FIBERSHEET_REFERENCE",
                                Path(__file__).resolve().parents[2] / "shared" / "reference" / "voxelyze"))
SMALL = SheetSpec(diameter_voxels=25)

# An asymmetric design on the 25 grid: two diagonal fibers on top, one axis and one steep fiber below.
ASYMMETRIC = FiberPattern(top=((2, 3, 20, 18), (5, 21, 16, 1)), bottom=((0, 12, 24, 12), (10, 1, 11, 23)))


def reference(name: str, kind: str = "aligned") -> np.ndarray:
    path = REFERENCE / f"{name}_{kind}.npy"
    if not path.exists():
        if os.environ.get("CI"):  # CI always has the references: a missing one is a failure, not a skip
            pytest.fail(f"Voxelyze reference {path} is missing")
        pytest.skip(f"Voxelyze reference {path} is not available")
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
