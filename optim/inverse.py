"""The mask net on its own: trained on simulated random designs, it starts a search (``evolve --masks``).

``train --imitation`` trains a mask net beside a policy. A search needs only the net: it reads the target
and proposes designs (``optim.masks``), and its decodes join the first generation, where the search's own
fresh designs would otherwise start from nothing. On reachable targets (the shapes of random designs, the
net's training distribution) that start halves the search's error at 2,400 sheets (bench/NOTES.md, "The
mask net starting the search").

A run folder (``fibersheet masks --out DIR``) holds:
    demos_seed{s}.npz          the simulated demonstrations (simulated once; a resumed run reads them)
    masks_seed{s}.pt           the net, its optimizer and random stream after every epoch: the checkpoint and
                               the file ``evolve --masks`` reads
    masks_seed{s}.card.json    the sheet, the fibers a face, the demonstrations and the losses
    tb/                        the losses by epoch
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec
from sim.grid import disc_mask

from .masks import MaskConfig, MaskDesigner, ensemble, fit_default, load_masks
from .memetic import design_key
from .run import RunError, write_json


def train_inverse(out: Path, *, sheets: int, fibers_per_face: int, spec: SheetSpec, relax: RelaxConfig,
                  config: MaskConfig, seed: int = 0, device: str = "cpu", resume: bool = False,
                  progress: bool = True) -> dict:
    """Simulate ``sheets`` random designs (those that settle with relief are kept) and train the mask net on
    them; returns the model card. A killed run resumes (``resume``) from the demonstrations and the last
    epoch, and ends as the uninterrupted run does."""
    from sim.devices import usable_cores

    from .imitation import kept_demonstrations
    from .masks import train_masks
    from .tb import ScalarWriter

    th = need_torch("fibersheet masks")
    if not isinstance(sheets, int) or sheets < 2:
        raise ValueError(f"the mask net needs at least 2 demonstration sheets, got {sheets!r}")
    out = Path(out)
    net, card_path = out / f"masks_seed{seed}.pt", out / f"masks_seed{seed}.card.json"
    settings = {"sheet": spec.to_dict(), "fibers_per_face": fibers_per_face, "sheets": sheets, "seed": seed,
                "relax": relax.to_dict(), "masks": config.to_dict()}
    config_path = out / "config.json"
    if resume:
        if not config_path.exists():
            raise RunError(f"{out}: nothing to resume (no config.json); start without --resume")
        saved, now = _fixed(json.loads(config_path.read_text())), _fixed(settings)
        diff = [key for key in now if saved.get(key) != now[key]]
        if diff:
            raise RunError(f"{out}: --resume with different settings ({', '.join(diff)}) than the run was started "
                           "with")
    elif out.exists() and any(out.iterdir()):
        raise RunError(f"{out} already holds files; pass --resume to continue its training or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json(config_path, settings)
    t0 = time.perf_counter()
    tops, genomes = kept_demonstrations(out / f"demos_seed{seed}.npz", sheets, fibers_per_face, spec, relax, device,
                                        seed, progress=progress)
    t1 = time.perf_counter()
    writer = ScalarWriter(out / "tb")
    threads = th.get_num_threads()
    th.set_num_threads(usable_cores())  # nothing is simulated while it trains
    try:
        designer = train_masks(tops, genomes, config, seed=seed, device=device, checkpoint=net, writer=writer,
                               progress=progress)
    finally:
        th.set_num_threads(threads)
        writer.close()
    epochs = designer.info["epochs"]
    card = {"file": net.name, "sheet": spec.to_dict(), "fibers_per_face": fibers_per_face,
            "demonstrations": {"simulated": sheets, "kept": len(tops), "seed": seed,
                               "distribution": "random designs (envs.targets.random_designs)"},
            "masks": config.to_dict(), "epochs": len(epochs), "time_limited": designer.info["time_limited"],
            "train_loss": epochs[-1]["train_loss"] if epochs else None,
            "validation_loss": epochs[-1]["validation_loss"] if epochs else None,
            "demonstrations_s": t1 - t0, "train_s": time.perf_counter() - t1}
    write_json(card_path, card)
    return card


def _fixed(settings: dict) -> dict:
    """The settings a resume must keep: all but the net's epochs and time limit, which may grow."""
    masks = {k: v for k, v in settings.get("masks", {}).items() if k not in ("epochs", "time_limit_s")}
    return {**settings, "masks": masks}


def default_decodes(population: int) -> int:
    """The mask net's decodes in a first generation of ``population`` when none are asked for: half of it, at
    most 24 (measured: 8 of 16 on the 25-voxel sheet's quick settings, level with 4 and ahead of 12; 24 of 48
    on the paper's sheet ahead of 12 with a net trained 5,000 steps; bench/NOTES.md, "The mask net
    starting the search" and "A sharper net and twice the decodes"). The cap keeps the host's decoding, which
    the restarts repeat, small beside a generation's simulation."""
    return min(24, max(1, population // 2))


# Restarts led by the net's further decodes: a search of 2,400 sheets at 48 a generation, patience 12,
# restarts at most three times (after generations 13, 26 and 39).
RESTARTS = 3

# Catalog lines tried in each fitted decode's fibers' place (masks.swap_face): on the paper's sheet they took
# the search to 1.18 % from 2.22 % at 2,400 sheets over 18 reachable targets (bench/NOTES.md, "Swap passes
# in the decode"). They apply where the decodes are fitted (masks.fit_default) and cost about 0.4 s a decode.
SWAPS = 8


def file_sha256(path) -> str:
    """A file's sha256, hex: a net file is rewritten after every epoch of its training, and a resumed run or
    comparison must start from the same net."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def need_torch(what: str):
    """torch, or a ValueError that says how to install it (the mask net is a torch network)."""
    try:
        import torch
    except ImportError:
        raise ValueError(f'{what} needs torch: pip install -e ".[rl]"') from None
    return torch


def read_masks(path: Path) -> MaskDesigner:
    """The mask net at ``path``, or a ValueError that names what is wrong with the file."""
    need_torch("--masks")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--masks {path}: no such file (fibersheet masks or train --imitation writes "
                         "masks_seed0.pt)")
    try:
        return load_masks(path)
    except Exception as exc:  # torch.load raises whatever the bytes provoke: name the file, not the unpickler
        raise ValueError(f"--masks {path}: not a mask net written by fibersheet masks or train --imitation "
                         f"({type(exc).__name__})") from None


@dataclass(frozen=True)
class MaskStarts:
    """The mask net's ``count`` decodes of the target (``MaskDesigner.designs``, seeded) as the first designs of
    every trial of a search, and ``restarts`` times ``count`` more, ``count`` to lead each of its first
    restarts (``Memetic``'s ``later``; 0: restarts from fresh designs alone). Called with the target (n, n)
    metres, NaN or anything off the disc."""

    path: Path
    count: int
    seed: int
    restarts: int = RESTARTS
    fit_lines: bool | None = None  # the decodes fitted off the catalog's lattice (None: masks.fit_default)
    symmetric: bool = True  # the decodes of the symmetric images' mean map and of each image's own
    also: tuple[Path, ...] = ()  # more nets for the sheet, read with the first as one ensemble
    swaps: int = SWAPS  # catalog lines tried in each fitted fiber's place (masks.swap_face; 0: none)

    @cached_property
    def designer(self) -> MaskDesigner:
        # read once, however many targets it starts
        return ensemble([read_masks(p) for p in (self.path, *self.also)]) if self.also else read_masks(self.path)

    @cached_property
    def sha256(self) -> str:
        self.designer  # a missing or broken file is named first
        return file_sha256(self.path)

    def check(self, n: int, k: int, population: int) -> None:
        designer = self.designer
        if designer.n != n:
            raise ValueError(f"--masks {self.path} is a mask net for the {designer.n}-voxel sheet, not {n}")
        if designer.k != k:
            raise ValueError(f"--masks {self.path} places {designer.k} fibers a face, not {k}")
        if not isinstance(self.count, int) or not 1 <= self.count <= population:
            raise ValueError(f"--decodes must be 1 to the population ({population}), got {self.count!r}")
        if not isinstance(self.swaps, int) or self.swaps < 0:
            raise ValueError(f"--decode-swaps must be a count of catalog lines (0: none), got {self.swaps!r}")
        if not isinstance(self.restarts, int) or self.restarts < 0:
            raise ValueError(f"the restarts' decodes must be a count of restarts (0: none), got {self.restarts!r}")

    def __call__(self, target: np.ndarray) -> np.ndarray:
        """int64 (count, 2, k, 4): the first generation's decodes alone."""
        return self._decode(target, self.count)

    def _decode(self, target: np.ndarray, count: int) -> np.ndarray:
        target = np.asarray(target, np.float64)
        disc = disc_mask(target.shape[-1])
        return self.designer.designs(np.where(disc, target, np.nan), count, self.seed, self.fit_lines,
                                     self.symmetric, self.swaps)

    def designs(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The first generation's decodes (count, 2, k, 4) and the restarts' (restarts, count, 2, k, 4), int64,
        from one seeded draw, whose first ``count`` are those of a start without restarts. The restarts get
        the draw's further designs that are new sheets, in order; a confident net decodes many alike, and
        the slots they leave repeat earlier ones, which the search skips as simulated (None: no new one)."""
        n = np.shape(target)[-1]
        every = self._decode(target, self.count * (1 + self.restarts))
        first, seen, new = every[:self.count], set(), []
        for i, design in enumerate(every):
            key = design_key(design, n)
            if key not in seen and i >= self.count:
                new.append(design)
            seen.add(key)
        if not new:
            return first, None
        slots = np.resize(np.arange(len(new)), self.restarts * self.count)
        return first, np.stack(new)[slots].reshape(self.restarts, self.count, *every.shape[1:])

    def to_dict(self) -> dict:
        fit = fit_default(self.designer.n) if self.fit_lines is None else self.fit_lines
        return {"masks": str(Path(self.path).resolve()), "decodes": self.count, "seed": self.seed,
                "sha256": self.sha256, "restarts": self.restarts, "fit_lines": fit, "symmetric": self.symmetric,
                "swaps": self.swaps if fit else 0,  # the swaps act on fitted decodes alone
                **({"also": [str(Path(p).resolve()) for p in self.also],
                    "also_sha256": [file_sha256(p) for p in self.also]} if self.also else {})}


def asked_starts(path, population: int, seed: int, decodes: int | None = None,
                 swaps: int | None = None) -> MaskStarts:
    """The ``MaskStarts`` that evolve and compare ask for: ``decodes`` (None: ``default_decodes`` of the
    population) and ``swaps`` (None: SWAPS) of the net at ``path``, not yet checked against the sheet."""
    return MaskStarts(Path(path), default_decodes(population) if decodes is None else decodes, seed,
                      swaps=SWAPS if swaps is None else swaps)
