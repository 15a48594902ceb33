"""The search's answers distilled into a policy's library.

A policy's library (``train --imitation``) holds random designs and their shapes: the ``design`` family of the
training distribution exactly, but far from its turned and scaled saddles and monkey saddles. The default
optimizer finds much better designs for those in a few hundred sheets. ``distill`` draws targets from the
policy's training distribution (a seed stream of its own, never the held-out set's), runs the search on each,
all of them in lockstep (one simulated batch a generation, ``optim.lockstep``), and keeps every search's best
design with its settled shape in distilled_seed{s}.npz beside the policy. ``design`` reads it as part of the
library: for its one-shot answer, and as a refinement's known designs (bench/NOTES.md, "The search distilled
into the library").

A checkpoint (distill_seed{s}.pkl: every search's state between two generations) is written at most every
``checkpoint_s`` seconds, so a killed run resumes with ``resume=True`` and ends as an unstopped one would.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec, simulate

from .evaluate import genome_to_pattern

FAMILIES = ("saddle", "monkey_saddle")  # the training families a search can beat the random library on


class DistillError(ValueError):
    """A distillation that cannot run as asked (its message names the problem)."""


@dataclass(frozen=True, kw_only=True)
class DistillConfig:
    """targets: training targets searched, the families taken in turn; budget: sheets per target's search;
    population: sheets per generation (the default optimizer's 48); keep: designs kept per search, its best
    and then its final pool's by rank; seed: the targets' draw and the searches' seeds; checkpoint_s: seconds
    between checkpoints at most (a generation boundary after that long)."""

    targets: int = 96
    budget: int = 480
    families: tuple[str, ...] = FAMILIES
    population: int = 48
    keep: int = 1
    seed: int = 0
    checkpoint_s: float = 60.0

    def __post_init__(self):
        for name in ("targets", "budget", "population", "keep"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise DistillError(f"distill {name} must be a positive integer, got {value!r}")
        if self.budget < self.population:
            raise DistillError(f"distill budget {self.budget} is less than one generation ({self.population} sheets)")
        if not self.families or any(f not in ("saddle", "monkey_saddle", "design") for f in self.families):
            raise DistillError(f"distill families must be some of saddle, monkey_saddle, design; got "
                               f"{','.join(self.families) or 'none'}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise DistillError(f"distill seed must be a non-negative integer, got {self.seed!r}")
        if not self.checkpoint_s > 0:
            raise DistillError(f"distill checkpoint_s must be positive, got {self.checkpoint_s!r}")

    def to_dict(self) -> dict:
        return {**asdict(self), "families": list(self.families)}


def distilled_path(path) -> Path:
    """distilled_seed{s}.npz beside a policy's model_seed{s}.zip (or its demos_seed{s}.npz)."""
    path = Path(path)
    return path.with_name("distilled_seed" + path.stem.partition("_seed")[2] + ".npz")


def _files(policy_path) -> tuple[Path, Path, Path]:
    out = distilled_path(policy_path)
    stem = out.stem.replace("distilled_seed", "distill_seed", 1)
    return out, out.with_name(stem + ".pkl"), out.with_name(stem + ".json")


def training_targets(meta: dict, config: DistillConfig, relax: RelaxConfig, device: str):
    """``config.targets`` targets (n, n), metres, from the policy's training distribution and how each was
    drawn."""
    from envs.targets import TargetDistribution

    dist = meta.get("distribution") or {}
    spec = SheetSpec.from_dict({**meta.get("sheet", {}), "diameter_voxels": meta["diameter_voxels"]})
    target_dist = TargetDistribution(spec=spec, fibers_per_face=meta["fibers_per_face"],
                                     scale_range=tuple(dist.get("scale_range", (0.5, 1.0))),
                                     pool_size=dist.get("pool_size", 64), pool_seed=dist.get("pool_seed", 12345),
                                     relax=relax, device=device)
    # A stream of its own: never an env's training draws, nor the held-out set's.
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(31,)))
    drawn = [target_dist.draw(config.families[i % len(config.families)], rng) for i in range(config.targets)]
    return spec, [d[0] for d in drawn], [d[1] for d in drawn]


def distill(policy_path, config: DistillConfig = DistillConfig(), *, device: str = "cpu", workers: int = 0,
            resume: bool = False, progress: bool = True) -> dict:
    """Search ``config.targets`` training targets and write their best designs and settled shapes beside the
    policy (``distilled_path``); returns the summary also written to distill_seed{s}.json. workers: processes
    for the searches' host work (0: in this process; the results do not depend on it)."""
    from tqdm import tqdm

    from .lockstep import call_all, generation, snapshot, start_groups, worker_count
    from .memetic import MemeticConfig
    from .policy import PolicyError, card_path, policy_meta
    from .run import read_pickle, save_checkpoint, write_json
    from .tb import ScalarWriter

    if not isinstance(workers, int) or workers < -1:
        raise DistillError(f"workers must be -1 (the cores less two), 0 (none) or a number of processes, "
                           f"got {workers!r}")
    policy_path = Path(policy_path)
    if not policy_path.stem.startswith("model_seed"):
        raise DistillError(f"{policy_path}: pass a model_seed*.zip written by 'fibersheet train'")
    meta = policy_meta(policy_path)  # the network itself is not needed
    if meta.get("target") != "distribution":
        raise PolicyError(f"{policy_path}: trained on one target ({meta.get('target')}), not the distribution; "
                          "there is no training distribution to distill")
    out, checkpoint, summary_path = _files(policy_path)
    settings = {"policy": policy_path.name, "config": config.to_dict()}
    if out.exists() and not resume:
        raise DistillError(f"{out} exists: this policy's library is distilled already (pass --resume to keep it, "
                           "or delete the file to distill again)")
    if out.exists():
        return json.loads(summary_path.read_text())
    saved = None
    if checkpoint.exists():
        if not resume:
            raise DistillError(f"{checkpoint}: an interrupted distillation; pass --resume to continue it or delete it")
        saved = read_pickle(checkpoint)
        if saved.get("settings") != settings:
            raise DistillError(f"{checkpoint}: --resume with other settings than the distillation was started with")
    elif resume:
        raise DistillError(f"{checkpoint}: nothing to resume; start without --resume")

    relax = RelaxConfig()
    spec, targets, draws = training_targets(meta, config, relax, device)
    n, k = spec.diameter_voxels, meta["fibers_per_face"]
    searches = [{"budget": config.budget, "top": t, "align": "plane",
                 "config": MemeticConfig(fibers_per_face=k, population=config.population, generations=10**6,
                                         trials=1, seed=search_seed(config.seed, i))}
                for i, t in enumerate(targets)]
    groups = start_groups(searches, worker_count(workers, len(searches)), n,
                          states=None if saved is None else saved["states"])
    done = 0 if saved is None else saved["generation"]
    writer = ScalarWriter(policy_path.parent / "tb" / summary_path.stem)
    generations = config.budget // config.population
    bar = tqdm(total=generations, initial=done, desc=f"distill {config.targets} targets", unit="gen",
               disable=not progress)
    timing, last = {"sim_s": 0.0}, time.perf_counter()
    try:
        while generation(groups, n, device, timing, relax) is not None:
            done += 1
            best = [e for got in call_all(groups, "best_errors") for e in got]
            writer.add_scalar("distill/mean_best_error", float(np.mean(best)), done * config.population)
            bar.set_postfix(mean_best=f"{100 * np.mean(best):.1f}%", refresh=False)
            bar.update()
            if time.perf_counter() - last > config.checkpoint_s:
                save_checkpoint(checkpoint, {"settings": settings, "generation": done, "states": snapshot(groups)})
                last = time.perf_counter()
        results = [r for got in call_all(groups, "results") for r in got]
        kept = [d for got in call_all(groups, "designs", [(config.keep,)] * len(groups)) for d in got]
    finally:
        bar.close()
        writer.close()
        for g in groups:
            g.close()
    genomes = np.concatenate(kept).astype(np.int64)
    source = np.repeat(np.arange(len(kept)), [len(d) for d in kept])  # the target each design was found for
    settled = simulate([genome_to_pattern(g) for g in genomes], spec=spec, config=relax, device=device)
    keep = settled.converged & ~settled.diverged
    if not keep.any():
        raise DistillError("no distilled design settled; nothing was written")
    np.savez(out, targets=settled.top[keep].astype(np.float32), genomes=genomes[keep], source=source[keep])
    summary = {**settings, "distilled": int(keep.sum()), "sheets": int(sum(r[2] for r in results)) + len(genomes),
               "errors": [r[1] for r in results], "mean_error": float(np.mean([r[1] for r in results])),
               "draws": draws, "file": out.name}
    write_json(summary_path, summary)
    card = card_path(policy_path)
    if card.exists():
        meta_now = json.loads(card.read_text())
        meta_now["distilled"] = {key: summary[key] for key in ("config", "distilled", "sheets", "mean_error", "file")}
        write_json(card, meta_now)
    checkpoint.unlink(missing_ok=True)
    return summary


def search_seed(seed: int, i: int) -> int:
    """The seed of the i-th target's search."""
    return int(np.random.SeedSequence(seed, spawn_key=(37, i)).generate_state(1)[0])
