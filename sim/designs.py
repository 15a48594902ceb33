"""Design files and the sheet they were made for.

A design file is one pattern, a list of them, or a run's ``best.json`` (a dict with a "designs" list). A
file from a run knows its sheet: ``best.json`` and ``design --out`` files carry a "sheet" (SheetSpec's
fields), and an older ``best.json`` has its run's ``config.json`` beside it. Simulating, printing or
measuring such a design on any other sheet would give a result for a sheet it was never made for, so the
recorded sheet decides, and a diameter or spec that contradicts it is an error. A bare pattern says nothing
of its sheet: it takes the one given (or the default), and an endpoint off that grid is an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

from .fibers import DesignError, FiberPattern, OffGridError
from .spec import SheetSpec, as_spec, load_spec


@dataclass
class DesignFile:
    """designs: the file's patterns, checked against ``sheet``; sheet: what to simulate them on; source:
    where the sheet came from (said to the user); recorded: whether the file itself decided it; best: the
    index of the file's best design ("best_trial" of a best.json, else 0)."""

    path: Path
    designs: list[FiberPattern]
    sheet: SheetSpec
    source: str
    recorded: bool
    best: int


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DesignError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DesignError(f"{path}: is a folder; give a design JSON such as {path / 'best.json'}") from None
    except UnicodeDecodeError:
        raise DesignError(f"{path}: not a text file; a design is JSON") from None
    except json.JSONDecodeError as exc:
        raise DesignError(f"{path}: not valid JSON ({exc})") from None


def _sheet_from(data, where: str) -> SheetSpec:
    try:
        return SheetSpec.from_dict(data)
    except (ValueError, TypeError) as exc:
        raise DesignError(f"{where}: its \"sheet\" is not a sheet spec ({exc})") from None


def recorded_sheet(path, data=None) -> tuple[SheetSpec | None, str]:
    """The sheet the file at ``path`` was made for, and where that was read; (None, "") if it does not say."""
    path = Path(path)
    data = _read_json(path) if data is None else data
    if isinstance(data, dict) and isinstance(data.get("sheet"), dict):
        return _sheet_from(data["sheet"], str(path)), str(path)
    if isinstance(data, dict) and "designs" in data:  # a run's best.json from before it carried its sheet
        config_path = path.parent / "config.json"
        if config_path.is_file():
            try:
                config = json.loads(config_path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                config = None
            if isinstance(config, dict) and isinstance(config.get("sheet"), dict):
                return _sheet_from(config["sheet"], str(config_path)), str(config_path)
            if isinstance(config, dict) and isinstance(config.get("diameter_voxels"), int):  # an early RL run
                return SheetSpec(diameter_voxels=config["diameter_voxels"]), str(config_path)
    return None, ""


def _given_sheet(spec, diameter, default_diameter: int, names) -> SheetSpec:
    """The asked-for sheet: the diameter (or the default) fills in where the spec leaves it out, and a spec
    that sets another is an error."""
    fill = default_diameter if diameter is None else diameter
    if spec is None:
        return SheetSpec(diameter_voxels=fill)
    if isinstance(spec, dict):
        sheet = SheetSpec.from_dict({"diameter_voxels": fill, **spec})
    elif isinstance(spec, (str, Path)):
        sheet = load_spec(spec, defaults={"diameter_voxels": fill})
    else:
        sheet = as_spec(spec)
    if diameter is not None and sheet.diameter_voxels != diameter:
        where = f" in {spec}" if isinstance(spec, (str, Path)) else ""
        raise ValueError(f"{names[0]} {diameter} disagrees with diameter_voxels {sheet.diameter_voxels}{where}; "
                         "give only one of them")
    return sheet


def _check_agrees(recorded: SheetSpec, source: str, spec, diameter, names) -> None:
    diameter_name, spec_name = names
    if diameter is not None and diameter != recorded.diameter_voxels:
        raise DesignError(f"the design was made for a {recorded.diameter_voxels}-voxel sheet ({source}); "
                          f"{diameter_name} {diameter} contradicts it. Leave {diameter_name} out: the sheet "
                          "comes from the design file")
    if spec is None:
        return
    # Fields a spec file or dict leaves out are the recorded sheet's: only what it sets can contradict.
    if isinstance(spec, (str, Path)):
        given = load_spec(spec, defaults=recorded.to_dict())
    elif isinstance(spec, dict):
        given = SheetSpec.from_dict({**recorded.to_dict(), **spec})
    else:
        given = as_spec(spec)
    differ = [f.name for f in fields(SheetSpec) if getattr(given, f.name) != getattr(recorded, f.name)]
    if differ:
        shown = ", ".join(f"{k} {getattr(given, k)} (the design's: {getattr(recorded, k)})" for k in differ)
        where = f" {spec}" if isinstance(spec, (str, Path)) else ""
        raise DesignError(f"the design was made for another sheet ({source}); {spec_name}{where} sets {shown}. "
                          f"Leave {spec_name} out to use the design's sheet, or copy the fibers into a file of "
                          "their own to try them on another sheet")


def read_design_file(path, spec=None, diameter: int | None = None, *, default_diameter: int = 50,
                     names: tuple[str, str] = ("diameter", "spec")) -> DesignFile:
    """Read a design file and decide its sheet.

    spec, diameter: the sheet asked for (a SheetSpec, a dict of its fields or a JSON file's path, and a
    shortcut for diameter_voxels), or None. A file that records its sheet decides it, and an asked-for
    sheet must agree with it; a bare pattern takes the asked-for sheet, or ``default_diameter`` voxels.
    names: how the messages call the diameter and the spec (the command line passes its options).
    """
    path = Path(path)
    data = _read_json(path)
    recorded, source = recorded_sheet(path, data)
    if recorded is not None:
        _check_agrees(recorded, source, spec, diameter, names)
        sheet = recorded
    else:
        sheet = _given_sheet(spec, diameter, default_diameter, names)
        if spec is not None:
            source = f"{names[1]} {spec}" if isinstance(spec, (str, Path)) else f"the given {names[1]}"
        elif diameter is not None:
            source = f"{names[0]} {diameter}"
        else:
            source = f"the default; {path.name} does not say which sheet it was made for"
    best = 0
    if isinstance(data, dict) and "designs" in data:
        best = data.get("best_trial", 0)
        data = data["designs"]
    items = data if isinstance(data, list) else [data]
    if not items:
        raise DesignError(f"{path}: holds no design")
    n = sheet.diameter_voxels
    try:
        designs = [FiberPattern.from_dict(d, n, name=f"{path.name} design {k}") for k, d in enumerate(items)]
    except DesignError as exc:
        if recorded is not None or not isinstance(exc, OffGridError):  # only the grid's size is the sheet's
            raise
        raise DesignError(f"{exc}; the sheet is {n} voxels across ({source}): give the sheet the design was made "
                          f"for with {names[0]} or {names[1]}") from None
    if not (isinstance(best, int) and 0 <= best < len(designs)):
        best = 0
    return DesignFile(path, designs, sheet, source, recorded is not None, best)
