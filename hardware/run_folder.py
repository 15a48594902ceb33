"""A calibration's run folder: its settings, its status and the checkpoint a killed run resumes from."""

from __future__ import annotations

import json
import os
import pickle
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from .calibration_problem import CalibrationError


def package_version() -> str:
    try:
        return version("fibersheet")
    except PackageNotFoundError:
        return "unknown"


def write_json(path: Path, obj):
    """Written whole or not at all: a kill leaves the old file or the new one."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


class RunFolder:
    """config.json (settings), status.json ("running" or "complete") and checkpoint.pkl in ``path``."""

    # Settings a resumed run may change: where it runs does not change what it computes.
    FREE = ("device",)

    def __init__(self, path: Path, settings: dict):
        self.path = Path(path)
        self.settings = settings
        self.checkpoint = self.path / "checkpoint.pkl"

    def check(self, resume: bool):
        if resume:
            if not self.checkpoint.exists():
                raise CalibrationError(f"{self.path}: nothing to resume (no checkpoint.pkl); start without --resume")
            saved = json.loads((self.path / "config.json").read_text())
            differ = [k for k in self.settings if k not in self.FREE and saved.get(k) != self.settings[k]]
            if differ:
                raise CalibrationError(f"{self.path}: --resume with other {', '.join(differ)} than the run was "
                                       "started with (a capture that changed counts); start a new run")
        elif self.path.exists() and any(self.path.iterdir()):
            raise CalibrationError(f"{self.path} already holds a run; pass --resume to continue it or choose "
                                   "another --out")

    def begin(self, state):
        self.path.mkdir(parents=True, exist_ok=True)
        write_json(self.path / "config.json", {**self.settings, "version": package_version()})
        write_json(self.path / "status.json", {"state": "running", "note": "a killed run continues with --resume"})
        self.save(state)

    def save(self, state):
        tmp = self.checkpoint.with_name(self.checkpoint.name + ".partial")
        tmp.write_bytes(pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(tmp, self.checkpoint)

    def load(self):
        try:
            return pickle.loads(self.checkpoint.read_bytes())
        except OSError:
            raise
        except Exception as exc:  # a truncated or foreign file fails in many ways
            raise CalibrationError(f"{self.checkpoint} is damaged ({type(exc).__name__}: {exc}); start again in "
                                   "a new --out, without --resume") from None

    def finish(self):
        write_json(self.path / "status.json", {"state": "complete"})

    def write(self, name: str, obj):
        write_json(self.path / name, obj)
