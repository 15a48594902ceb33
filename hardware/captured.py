"""A capture folder as ``fibersheet capture`` writes it, read back for calibration.

The folder is self-contained: ``design.json`` is the one design that was measured, with the sheet it
was simulated on (``"sheet"``), and ``markers.json`` holds each marker's ``height_m``: metres above the
uninflated sheet's plane, as measured (the resting tilt is still in it; the transfer error removes it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim import FiberPattern, SheetSpec
from sim.designs import read_design_file
from sim.grid import marker_blocks

DESIGN_FILE = "design.json"
MARKERS_FILE = "markers.json"
MAX_HEIGHT_M = 1.0  # an inflated sheet of tens of centimetres rises centimetres, not metres


class CaptureDirError(ValueError):
    """A capture folder that calibrate cannot use; the message names the folder and the file."""


@dataclass
class CaptureData:
    """folder: where it was read; pattern: the design measured; sheet: the sheet it was made for (the
    design's recorded "sheet"); heights_m: float (20,), metres, the measured marker heights."""

    folder: Path
    pattern: FiberPattern
    sheet: SheetSpec
    heights_m: np.ndarray

    @property
    def name(self) -> str:
        return self.folder.name


def write_design(folder, pattern: FiberPattern, sheet: SheetSpec, source: str = "") -> Path:
    """design.json: the measured design with its sheet, so the folder alone says what was measured."""
    path = Path(folder) / DESIGN_FILE
    data = {**pattern.to_dict(), "sheet": sheet.to_dict()}
    if source:
        data["name"] = source
    path.write_text(json.dumps(data, indent=1))
    return path


def write_marker_heights(folder, heights_m, **extra) -> Path:
    """A minimal markers.json (only ``height_m`` per marker), for captures that did not come from a camera."""
    path = Path(folder) / MARKERS_FILE
    markers = [{"marker": j, "height_m": float(h)} for j, h in enumerate(np.asarray(heights_m, float))]
    path.write_text(json.dumps({"markers": markers, **extra}, indent=1))
    return path


def _read_heights(path: Path, count: int) -> np.ndarray:
    try:
        data = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise CaptureDirError(f"{path}: not a text file; markers.json is JSON") from None
    except json.JSONDecodeError as exc:
        raise CaptureDirError(f"{path}: not valid JSON ({exc})") from None
    markers = data.get("markers") if isinstance(data, dict) else None
    if not isinstance(markers, list):
        raise CaptureDirError(f"{path}: no \"markers\" list; is this a markers.json written by fibersheet capture?")
    if len(markers) != count:
        raise CaptureDirError(f"{path}: holds {len(markers)} markers; the sheet has {count}")
    heights = np.full(count, np.nan)
    for k, m in enumerate(markers):
        j = m.get("marker", k) if isinstance(m, dict) else None
        h = m.get("height_m") if isinstance(m, dict) else None
        if not isinstance(j, int) or not 0 <= j < count:
            raise CaptureDirError(f"{path}: entry {k} names no marker 0..{count - 1}")
        if not isinstance(h, (int, float)) or isinstance(h, bool) or not math.isfinite(h):
            raise CaptureDirError(f"{path}: marker {j} has no finite \"height_m\" (got {h!r}); a capture of "
                                  "before markers.json kept the heights cannot be calibrated: capture it again")
        if abs(h) > MAX_HEIGHT_M:
            raise CaptureDirError(f"{path}: marker {j} is {h:g} m from the sheet's plane; heights are in metres, "
                                  f"and a marker more than {MAX_HEIGHT_M:g} m away is not on the sheet")
        heights[j] = h
    missing = np.flatnonzero(np.isnan(heights))
    if len(missing):
        raise CaptureDirError(f"{path}: marker(s) {', '.join(map(str, missing))} appear nowhere (others twice)")
    return heights


def read_capture_dir(folder) -> CaptureData:
    """The design and the marker heights of one capture folder, or a CaptureDirError that says what is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        what = "is a file, not a capture folder" if folder.exists() else "no such capture folder"
        raise CaptureDirError(f"{folder}: {what}")
    design_path, markers_path = folder / DESIGN_FILE, folder / MARKERS_FILE
    for path, what in ((design_path, "the design it measured"), (markers_path, "the measured marker heights")):
        if not path.is_file():
            raise CaptureDirError(f"{folder}: no {path.name} ({what}); a capture folder is what fibersheet capture "
                                  "writes, and captures made before it copied the design need it again")
    found = read_design_file(design_path)
    if not found.recorded:
        raise CaptureDirError(f"{design_path}: says nothing of the sheet it was made for (no \"sheet\"); "
                              "fibersheet capture writes it")
    if len(found.designs) != 1:
        raise CaptureDirError(f"{design_path}: holds {len(found.designs)} designs; a capture's design.json is "
                              "the one design that was measured")
    count = len(marker_blocks(found.sheet.diameter_voxels))
    return CaptureData(folder, found.designs[0], found.sheet, _read_heights(markers_path, count))
