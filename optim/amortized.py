"""Amortized design: a trained policy designs for a target in one pass, alone or as the start of a short search.

- ``one_shot``: the policy's deterministic design for each of many targets, the policy run on all of them as
  one batch and the designs simulated as one batch.
- ``refine``: the policy's design (and samples of the policy around it), the library's nearest designs and
  the mask net's decodes (``optim.masks``), where the policy has them, as the first generation of the default
  optimizer (``optim.memetic``), run by ``optim.run.evolve`` with its run folder, checkpoints and resume.
- ``held_out_report``: both on the fixed held-out set (``envs.held_out``), written to a folder.
- ``ModelCard``: the JSON card ``train`` writes beside each policy, and the held-out error it reports.
"""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import numpy as np

from sim import RelaxConfig, SheetSpec, simulate
from sim.metrics import simulation_error

from .policy import PolicyError, card_path, load_policy, one_torch_thread


def _sheet(meta: dict) -> SheetSpec:
    # diameter_voxels decides the grid (older policies record only that); "sheet" the rest.
    return SheetSpec.from_dict({**meta.get("sheet", {}), "diameter_voxels": meta["diameter_voxels"]})


def policy_envs(model, meta: dict, targets, *, device: str = "cpu", relax: RelaxConfig = RelaxConfig()) -> list:
    """One FiberSheetEnv per target (a name, a .npy path or an (n, n) array), each reset, checked against the
    policy's spaces."""
    from envs import FiberSheetEnv

    envs = [FiberSheetEnv(target=t, fibers_per_face=meta["fibers_per_face"], action_type=meta["action"],
                          spec=_sheet(meta), relax=relax, device=device) for t in targets]
    if model.observation_space != envs[0].observation_space or model.action_space != envs[0].action_space:
        raise PolicyError(f"the policy was trained for another sheet or action space ({model.observation_space}, "
                          f"{model.action_space} vs {envs[0].observation_space}, {envs[0].action_space})")
    for env in envs:
        env.reset(seed=0)
    return envs


def _stack(envs) -> dict:
    obs = [env.observation() for env in envs]
    return {key: np.stack([o[key] for o in obs]) for key in obs[0]}


def place_all(model, envs, deterministic: bool = True):
    """Run the policy on every env at once until each design is complete (nothing is simulated: the observation
    holds the target and the fibers, never a shape, so no policy needs the shapes on the way)."""
    with one_torch_thread():
        for _ in range(2 * envs[0].k):
            actions, _ = model.predict(_stack(envs), deterministic=deterministic)
            for env, action in zip(envs, actions):
                env.place(action)


def one_shot(model, meta: dict, targets, *, device: str = "cpu", relax: RelaxConfig = RelaxConfig()) -> dict:
    """The policy's deterministic design for each target; ``{"rows": [...], "policy_s", "simulate_s"}``, a row per
    target with its error (scored as the env scores that target), design, top heights, converged."""
    envs = policy_envs(model, meta, targets, device=device, relax=relax)
    t0 = time.perf_counter()
    place_all(model, envs)
    t1 = time.perf_counter()
    result = simulate([env.pattern() for env in envs], spec=envs[0].spec_sheet, config=relax, device=device)
    t2 = time.perf_counter()
    rows = []
    for k, env in enumerate(envs):
        _, _, info = env.finish(result.top[k], bool(result.diverged[k]), bool(result.converged[k]))
        row = {"error": float("inf") if info["error"] is None else info["error"], "design": info["design"],
               "converged": info["converged"], "diverged": info["diverged"], "align": env.align,
               "top": result.top[k]}
        if env.align is not None and not info["diverged"]:  # a user's target: the literal Eq. 1 beside it
            row["error_eq1"] = float(simulation_error(result.top[k], env.target))
        rows.append(row)
    return {"rows": rows, "policy_s": t1 - t0, "simulate_s": t2 - t1, "sheet": envs[0].spec_sheet.to_dict()}


def library_path(policy_path) -> Path | None:
    """A policy's library of designs whose settled shapes are known, or None: the demonstrations that ``train
    --imitation`` simulated (demos_seed{s}.npz beside model_seed{s}.zip), or where it has none the search's
    answers that ``distill`` wrote (distilled_seed{s}.npz). ``library_arrays`` reads the two together."""
    from .distill import distilled_path

    path = Path(policy_path)
    if not path.stem.startswith("model_seed"):
        return None
    demos = path.with_name(path.stem.replace("model_seed", "demos_seed", 1) + ".npz")
    for library in (demos, distilled_path(path)):
        if library.exists():
            return library
    return None


def distilled_count(policy_path) -> int:
    """How many designs ``distill`` added to the policy's library (0: none)."""
    from .distill import distilled_path

    path = distilled_path(policy_path)
    if not Path(policy_path).stem.startswith("model_seed") or not path.exists():
        return 0
    with np.load(path) as saved:
        return len(saved["genomes"])


def _stamp(path) -> tuple[str, int, int]:
    """A file's key for the caches below: its resolved path, modification time and size, so that a file
    written again (a policy trained on) is read again."""
    path = Path(path).resolve()
    stat = path.stat()
    return str(path), stat.st_mtime_ns, stat.st_size


@lru_cache(maxsize=2)
def _library_arrays(*stamps: tuple[str, int, int]) -> tuple[np.ndarray, np.ndarray]:
    shapes, genomes = [], []
    for path, _, _ in stamps:
        with np.load(path) as saved:
            shapes.append(saved["targets"].astype(np.float32, copy=False))
            genomes.append(saved["genomes"])
    shapes, genomes = (np.concatenate(shapes), np.concatenate(genomes)) if len(stamps) > 1 else (shapes[0],
                                                                                                 genomes[0])
    shapes.setflags(write=False)  # shared by every later lookup
    genomes.setflags(write=False)
    return shapes, genomes


def library_arrays(library) -> tuple[np.ndarray, np.ndarray]:
    """(shapes float32 (L, n, n), genomes int64 (L, 2, k, 4)) of a library, with the distilled designs beside a
    demonstrations file after its own (``optim.distill``), read once per process and set of files: a designer
    asked for many targets one call at a time should not read tens of megabytes for each."""
    from .distill import distilled_path

    library = Path(library)
    files = [library]
    if library.stem.startswith("demos_seed") and distilled_path(library).exists():
        files.append(distilled_path(library))
    return _library_arrays(*[_stamp(f) for f in files])


@lru_cache(maxsize=2)
def _mask_designer(path: str, mtime_ns: int, size: int):
    from .masks import load_masks

    return load_masks(path)


def library_errors(shapes: np.ndarray, targets, aligns) -> np.ndarray:
    """(len(targets), 8, len(shapes)): Eq. 1 of every shape of the library (shapes (L, n, n), metres) in each of
    the grid's 8 symmetries against each target (n, n), scored as ``simulation_error(image, target,
    align=align)`` scores it. The image of a shape against a target scores as the shape against the target's
    inverse image (the same voxels, and a plane maps to a plane), so the library is projected once per mask
    and every (target, symmetry) pair is one row of an L1 distance matrix."""
    import torch

    from sim.metrics import plane_basis, remove_plane

    from .imitation import symmetries

    n = shapes.shape[-1]
    src, _ = symmetries(n)
    flat = shapes.reshape(len(shapes), -1)
    out = np.empty((len(targets), 8, len(shapes)))
    groups: dict = {}  # (mask bytes, align) -> (mask, [(target index, symmetry, the target's inverse image)])
    for e, (target, align) in enumerate(zip(targets, aligns)):
        simulation_error(flat[:1].reshape(1, n, n), target, align=align)  # the target's own checks, and message
        values = np.asarray(target, np.float64).ravel()
        for sym in range(8):
            image = np.empty(n * n)
            image[src[sym]] = values
            inside = np.isfinite(image)
            groups.setdefault((inside.tobytes(), align), (inside, []))[1].append((e, sym, image[inside]))
    for (_, align), (inside, rows) in groups.items():
        lib, wanted = flat[:, inside].astype(np.float64), np.stack([r[2] for r in rows])
        if align == "plane":  # the plane of s - t is the plane of s less the plane of t: remove each once
            basis = plane_basis(n, inside.reshape(n, n))
            lib, wanted = remove_plane(lib, basis), remove_plane(wanted, basis)
        dist = torch.cdist(torch.from_numpy(lib), torch.from_numpy(wanted), p=1).numpy()  # (L, rows)
        denom = np.abs(wanted).sum(axis=1)
        for k, (e, sym, _) in enumerate(rows):
            out[e, sym] = dist[:, k] / denom[k]
    return out


def library_designs(library, envs, count: int = 1) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each env's target, (genomes (count, 2, k, 4), errors (count,), shapes (count, n, n), metres, NaN off
    the disc): the library's designs whose settled shapes score best against it, best first, scored as the env
    scores that target. Each design is also looked
    up in the grid's 8 symmetries (``optim.imitation.symmetries``: the image of a design settles into the
    image of its shape), so the library counts eight times its size. Nothing is simulated: a design for a new
    target at the cost of comparing it with every shape in the library."""
    from .imitation import map_genomes, symmetries

    shapes, genomes = library_arrays(library)
    n = envs[0].target.shape[0]
    if shapes.shape[1:] != envs[0].target.shape or genomes.shape[2] != envs[0].k:
        raise PolicyError(f"{library}: its designs are for another sheet or fiber count than the policy's")
    src, maps = symmetries(n)
    errors = library_errors(shapes, [env.target for env in envs], [env.align for env in envs])
    out = []
    for e in range(len(envs)):
        best = np.argsort(errors[e].ravel(), kind="stable")[:count]
        sym, idx = np.divmod(best, len(shapes))
        found = np.stack([map_genomes(genomes[i], maps[s]) for s, i in zip(sym, idx)])
        images = np.stack([shapes[i].ravel()[src[s]].reshape(n, n) for s, i in zip(sym, idx)])
        out.append((found, errors[e].ravel()[best], images))
    return out


def nearest_designs(policy_path, model, meta: dict, targets, count: int = 1, *, device: str = "cpu",
                    relax: RelaxConfig = RelaxConfig()) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """``library_designs`` for the targets from the library beside ``policy_path``, or None when it has none."""
    library = library_path(policy_path)
    if library is None:
        return None
    return library_designs(library, policy_envs(model, meta, targets, device=device, relax=relax), count)


BATCH_LAYOUTS = 0.25  # of a batch: the target quadric's textbook layouts, at most (they are few)
BATCH_MASKS = 0.25  # of a batch: the mask net's decodes, where the policy has one
BATCH_CROSSES = 0.25  # of a batch, at most: the library's nearest designs with their faces crossed
# Of a batch, at most: the library's nearest designs with one face moved whole. Off by default: beside the
# crosses they crowd out the policy's samples (bench/NOTES.md, "One batch of candidates").
BATCH_SHIFTS = 0.0
SHIFTS_PER_DESIGN = 10  # face moves of one library design, fewest (``moves.face_moves`` gives up to 20)


def _check_batch(batch, crosses, shifts=0.0):
    if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
        raise ValueError(f"--batch takes a number of sheets to simulate together (at least 1), got {batch!r}")
    for name, share in (("crosses", crosses), ("shifts", shifts)):
        if not 0 <= share <= 1:
            raise ValueError(f"{name} is a share of the batch in [0, 1], got {share!r}")


def cross_sources(count: int) -> int:
    """How many of the library's nearest designs ``crossed_faces`` crosses for ``count`` designs: the fewest m
    with m (m - 1) ordered pairs >= count."""
    return int(np.ceil((1 + np.sqrt(1 + 4 * count)) / 2 - 1e-9))


def crossed_faces(nearest: np.ndarray, count: int) -> list[np.ndarray]:
    """Up to ``count`` designs that take the top face of one of ``nearest`` (j, 2, k, 4), best first, and the
    bottom face of another: the pairs of the fewest designs that give ``count``, the pairs of better designs
    first. Each face bends the sheet its own way, so two near designs can each bring the face the other lacks
    (bench/NOTES.md, "One batch of candidates")."""
    m = min(len(nearest), cross_sources(count))
    pairs = sorted(((a, b) for a in range(m) for b in range(m) if a != b), key=lambda p: (p[0] + p[1], p))
    return [np.stack([nearest[a][0], nearest[b][1]]) for a, b in pairs[:count]]


def shifted_faces(nearest: np.ndarray, count: int, n: int) -> list[np.ndarray]:
    """Up to ``count`` designs that are one of ``nearest`` (j, 2, k, 4), best first, with one face moved whole
    (``moves.face_moves``: shifted a voxel, or its fibers spread or drawn together), the best design's moves
    first. A library design is near the target in shape, and a whole face moved a voxel is a step the
    library's sampling rarely holds (bench/NOTES.md, "One batch of candidates")."""
    from .moves import face_moves

    out = []
    for genome in nearest:
        if len(out) >= count:
            break
        out.extend(face_moves(genome, n)[:count - len(out)])
    return out


def batch_designs(policy_path, model, meta: dict, env, batch: int, seed: int, *, nearest: np.ndarray | None = None,
                  decodes: np.ndarray | None = None, crosses: float = BATCH_CROSSES, shifts: float = BATCH_SHIFTS,
                  device: str = "cpu", relax: RelaxConfig = RelaxConfig()) -> tuple[np.ndarray, list[str]]:
    """One batch's candidates for the target of ``env`` (a ``policy_envs`` env): int64 (m, 2, k, 4), m <= ``batch``
    distinct sheets, and where each came from. First the policy's deterministic design, then the textbook
    layouts of the target's best quadric (``moves.even_lattices``, at most ``BATCH_LAYOUTS`` of the batch, none
    where the quadric explains under ``moves.EVEN_FIT`` of the target), the mask net's decodes
    (``BATCH_MASKS``, where the policy has a mask net; ``decodes`` when the caller has drawn them for many
    targets at once), with ``nearest`` (the library's nearest designs, best
    first) their faces crossed (``crossed_faces``, a ``crosses`` share at most) and one face moved whole
    (``shifted_faces``, a ``shifts`` share at most), then samples of the policy
    (seeded) for the rest. Designs that cover the same voxels are one sheet, and none is one of ``nearest``,
    whose shapes the library holds."""
    from .memetic import design_key
    from .moves import even_lattices, target_quadric

    _check_batch(batch, crosses, shifts)
    n, k = meta["diameter_voxels"], meta["fibers_per_face"]
    layouts = even_lattices(target_quadric(env.target), k, n)[:int(BATCH_LAYOUTS * batch)]
    if decodes is None and batch > 1:
        found = mask_designs(policy_path, meta, [env.target], int(BATCH_MASKS * batch), seed)
        decodes = None if found is None else found[0]
    decodes = [] if decodes is None else list(decodes[:int(BATCH_MASKS * batch)])
    crossed = [] if nearest is None else crossed_faces(nearest, int(crosses * batch))
    shifted = [] if nearest is None else shifted_faces(nearest, int(shifts * batch), n)
    rest = batch - 1 - len(layouts) - len(decodes) - len(crossed) - len(shifted)
    samples = policy_designs(model, meta, env.target, max(0, rest), seed, device=device, relax=relax)
    order = [*((g, "layout") for g in layouts), *((g, "masks") for g in decodes),
             *((g, "crossed library") for g in crossed), *((g, "shifted library") for g in shifted),
             *((g, "policy sample") for g in samples[1:])]
    out, sources = [samples[0]], ["policy"]
    seen = {design_key(g, n) for g in [samples[0], *([] if nearest is None else nearest)]}
    for genome, source in order:
        key = design_key(genome, n)
        if key not in seen and len(out) < batch:
            seen.add(key)
            out.append(genome)
            sources.append(source)
    return np.stack(out).astype(np.int64), sources


def one_batch(policy_path, model, meta: dict, targets, batch: int, *, seed: int = 0, crosses: float = BATCH_CROSSES,
              shifts: float = BATCH_SHIFTS, device: str = "cpu", relax: RelaxConfig = RelaxConfig()) -> list[dict]:
    """For each target, the best of ``batch_designs`` (every target's candidates simulated as one batch, so on a
    GPU a batch of tens costs about what one sheet does) and of the library's nearest shape, which needs no
    simulation. A row per target: ``error`` (scored as the env scores that target), ``design``, ``source``
    (policy, layout, masks, crossed library, shifted library, policy sample or library), ``sheets``
    (simulated), ``policy_error`` (the deterministic design's), ``library_error`` when there is a library,
    ``error_eq1`` for a user's target, and the times: ``design_s`` (choosing the candidates) and ``total_s``
    (everything, the simulation included)."""
    from .evaluate import genome_to_pattern

    _check_batch(batch, crosses, shifts)
    t0 = time.perf_counter()
    envs = policy_envs(model, meta, targets, device=device, relax=relax)
    library = library_path(policy_path)
    wanted = max(cross_sources(int(crosses * batch)), -(-int(shifts * batch) // SHIFTS_PER_DESIGN))
    near = None if library is None else library_designs(library, envs, wanted)
    # The mask net loaded once for every target's decodes.
    decodes = mask_designs(policy_path, meta, [env.target for env in envs], int(BATCH_MASKS * batch), seed) \
        if batch > 1 else None
    sets = [batch_designs(policy_path, model, meta, env, batch, seed, nearest=None if near is None else near[e][0],
                          decodes=None if decodes is None else decodes[e], crosses=crosses, shifts=shifts,
                          device=device, relax=relax) for e, env in enumerate(envs)]
    t1 = time.perf_counter()
    patterns = [genome_to_pattern(g) for genomes, _ in sets for g in genomes]
    result = simulate(patterns, spec=envs[0].spec_sheet, config=relax, device=device)
    rows, start = [], 0
    for e, (env, (genomes, sources)) in enumerate(zip(envs, sets)):
        span = slice(start, start + len(genomes))
        start = span.stop
        tops, bad = result.top[span], result.diverged[span]
        errors = np.where(bad, np.inf, simulation_error(tops, env.target, align=env.align))
        best = int(np.argmin(errors))
        row = {"error": float(errors[best]), "design": patterns[span][best].to_dict(), "source": sources[best],
               "sheets": len(genomes), "policy_error": float(errors[0]),
               "converged": bool(result.converged[span][best]), "align": env.align, "top": tops[best]}
        if env.align is not None and np.isfinite(errors[best]):  # a user's target: the literal Eq. 1 beside it
            row["error_eq1"] = float(simulation_error(tops[best], env.target))
        if near is not None:
            library, library_error = near[e][0][0], float(near[e][1][0])
            row["library_error"] = library_error
            if library_error < row["error"]:  # the library's nearest shape beats every simulated candidate
                row.update(error=library_error, design=genome_to_pattern(library).to_dict(), source="library",
                           top=None)
                row.pop("error_eq1", None)
        rows.append(row)
    total = time.perf_counter() - t0
    for row in rows:
        row.update(design_s=(t1 - t0) / len(rows), total_s=total / len(rows))
    return rows


def design(policy_path, target, *, batch: int = 1, seed: int = 0, device: str = "cpu",
           relax: RelaxConfig = RelaxConfig()) -> dict:
    """The policy's design for ``target`` (``batch`` 1: its deterministic episode; more: the best of
    ``one_batch``), or the library's nearest design where that is better: the design, its error, the times."""
    model, meta = load_policy(policy_path)
    row = one_batch(policy_path, model, meta, [target], batch, seed=seed, device=device, relax=relax)[0]
    row.pop("top")
    return {**row, "sheet": _sheet(meta).to_dict()}


def policy_designs(model, meta: dict, target, samples: int, seed: int, *, device: str = "cpu",
                   relax: RelaxConfig = RelaxConfig()) -> np.ndarray:
    """int64 (1 + samples, 2, k, 4): the policy's deterministic design, then ``samples`` drawn from the policy
    (its action distribution, seeded), in the optimizers' genome encoding."""
    import torch

    envs = policy_envs(model, meta, [target] * (1 + samples), device=device, relax=relax)
    place_all(model, envs[:1])
    if samples:
        with torch.random.fork_rng(devices=[]):  # seeded, and leaves the caller's random stream alone
            torch.manual_seed(seed)
            place_all(model, envs[1:], deterministic=False)
    return np.array([[env._fibers["top"], env._fibers["bottom"]] for env in envs], dtype=np.int64)


# The library's nearest designs a refinement starts from as known designs, their shapes the library's own (0:
# none; the library's share of the first generation is simulated again instead). 32 are more than a generation
# of a short refinement, so its surrogate screens the first generation already (bench/NOTES.md, "Known designs").
REFINE_KNOWN = 32


def refine_library(population: int) -> int:
    """How many of the library's nearest designs a refinement of ``population`` a generation asks for."""
    return max(1, start_shares(population, True, True)["library"], REFINE_KNOWN)


def refine_population(budget: int) -> int:
    """Sheets per generation of a refinement: 48 (the default optimizer's) for long ones, fewer for short ones
    so that 100 sheets give ten generations around the policy's design (ten of 10 beat five of 20 on every
    seed and library measured: bench/NOTES.md, "The refinement's generation size")."""
    return min(48, max(2, budget // 10))


def mask_designs(policy_path, meta: dict, targets, count: int, seed: int) -> list[np.ndarray] | None:
    """For each target, the mask net's ``count`` decodes (int64 (count, 2, k, 4), ``MaskDesigner.designs``)
    from masks_seed{s}.pt beside ``policy_path``, or None when the policy has no mask net."""
    from .masks import mask_path

    path = mask_path(policy_path) if policy_path is not None else None
    if path is None or not path.exists():
        return None
    designer = _mask_designer(*_stamp(path))  # read once per process and file, as the library is
    if designer.n != meta["diameter_voxels"] or designer.k != meta["fibers_per_face"]:
        raise PolicyError(f"{path}: a mask net for another sheet or fiber count than the policy's")
    from sim.targets import load_target

    return [designer.designs(load_target(t, _sheet(meta)), count, seed) for t in targets]


def start_shares(population: int, library: bool, masks: bool) -> dict:
    """How many designs of a refinement's first generation each start gives: the policy (its deterministic
    design and samples), the library's nearest designs, the mask net's decodes; the rest are the optimizer's
    own fresh designs. Without a mask net the policy gives half and the library a quarter; with one, each of
    the three a quarter (the mask net's decodes suit shapes like its training data, the policy and library
    the analytic shapes: bench/NOTES.md)."""
    quarter = population // 4
    return {"policy": max(1, quarter if masks else population // 2), "library": quarter if library else 0,
            "masks": quarter if masks else 0}


def refine(run_dir, target, model, meta: dict, *, budget: int, seed: int = 0, device: str = "cpu",
           relax: RelaxConfig = RelaxConfig(), resume: bool = False, progress: bool = True,
           label: str | None = None, policy_path=None, nearest: np.ndarray | None = None,
           masks: np.ndarray | None = None, nearest_tops: np.ndarray | None = None) -> dict:
    """The policy's design as the start of the default optimizer's search of ``budget`` sheets (the policy's
    design among them). The first generation holds the policy's deterministic design and samples around it;
    with ``nearest``, designs (j, 2, k, 4) best first such as the library's nearest (``nearest_designs``);
    with ``masks``, designs (j, 2, k, 4) such as the mask net's decodes (``mask_designs``); each in the
    shares of ``start_shares``; the rest are the optimizer's own fresh designs. With ``nearest_tops``, the
    settled tops (j, n, n) of ``nearest`` (a library's shapes), the first REFINE_KNOWN nearest designs are not
    simulated again: the search starts with them as known designs (``Memetic(known=)``), in its pool and its
    surrogate's data at no cost in sheets, and their share of the first generation goes to fresh designs.
    Returns evolve's summary with ``policy_error`` (the policy's design as simulated in the search) and
    ``policy_design``."""
    from .evaluate import genome_to_pattern
    from .memetic import Memetic, MemeticConfig, design_key
    from .run import evolve, load_checkpoint

    if not isinstance(budget, int) or budget < 2:
        raise ValueError(f"--refine takes a number of sheets (at least 2: a generation of the search), got {budget!r}")
    population = refine_population(budget)
    shares = start_shares(population, nearest is not None, masks is not None)
    genomes = policy_designs(model, meta, target, shares["policy"] - 1, seed, device=device, relax=relax)
    known = None
    if nearest is not None and nearest_tops is not None and REFINE_KNOWN > 0:
        known = (nearest[:REFINE_KNOWN], nearest_tops[:REFINE_KNOWN])
    elif nearest is not None:
        genomes = np.concatenate([genomes, nearest[:shares["library"]]])
    if masks is not None:
        genomes = np.concatenate([genomes, masks[:shares["masks"]]])
    config = MemeticConfig(fibers_per_face=meta["fibers_per_face"], population=population,
                           generations=-(-budget // population), trials=1, seed=seed)
    run_dir = Path(run_dir)
    summary = evolve(run_dir, target, Memetic(config, initial=genomes, known=known), _sheet(meta), relax, device,
                     resume=resume, progress=progress, budget=budget, label=label or "refine")
    memo = load_checkpoint(run_dir / "checkpoint.pkl").memo[0]
    policy_error = memo.get(design_key(genomes[0], meta["diameter_voxels"]))
    first = genome_to_pattern(genomes[0]).to_dict()
    (run_dir / "policy.json").write_text(json.dumps({"policy": None if policy_path is None else str(policy_path),
                                                     "policy_design": first, "policy_error": policy_error,
                                                     "starts": shares, "initial_designs": genomes.tolist(),
                                                     "known_designs": 0 if known is None else len(known[0])},
                                                    indent=1))
    return {**summary, "policy_error": policy_error, "policy_design": first}


def held_out_report(policy_path, out, *, refine_sheets: int = 0, batch: int = 1, seed: int = 0,
                    device: str = "cpu", relax: RelaxConfig = RelaxConfig(), resume: bool = False,
                    progress: bool = True) -> dict:
    """Score a policy on its held-out set (the model card's definition), one-shot, with ``batch`` > 1 as the best
    of one batch (``one_batch``) and, with ``refine_sheets``, refined; writes out/held_out.json, held_out.md,
    held_out.png, targets/NAME.npy and refine/NAME/."""
    from envs.held_out import ALIGN, describe, held_out_set

    model, meta = load_policy(policy_path)
    held = meta.get("held_out") or describe(2, 2024)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not resume:
        raise ValueError(f"{out} already holds results; pass --resume to continue them or choose another --out")
    targets = held_out_set(_sheet(meta), per_family=held["per_family"], seed=held["seed"],
                           fibers_per_face=meta["fibers_per_face"], relax=relax, device=device)
    (out / "targets").mkdir(parents=True, exist_ok=True)
    paths = []
    for t in targets:
        paths.append(out / "targets" / f"{t.name}.npy")
        np.save(paths[-1], t.heights)
    shot = one_shot(model, meta, [t.heights for t in targets], device=device, relax=relax)
    shares = start_shares(refine_population(refine_sheets), True, True) if refine_sheets else None
    decodes = mask_designs(policy_path, meta, [t.heights for t in targets], shares["masks"], seed) \
        if refine_sheets else None
    library = library_path(policy_path)
    if library is not None:
        from .evaluate import genome_to_pattern

        t0 = time.perf_counter()
        # As many as a refinement takes from the library; the first is the library's one-shot design.
        count = refine_library(refine_population(refine_sheets)) if refine_sheets else 1
        near = nearest_designs(policy_path, model, meta, [t.heights for t in targets], count, device=device,
                               relax=relax)
        library_s = (time.perf_counter() - t0) / len(targets)
    t0 = time.perf_counter()
    one_shot(model, meta, [targets[0].heights], device=device, relax=relax)  # one design, as a user would ask
    single_s = time.perf_counter() - t0
    batched = None
    if batch > 1:
        batched = one_batch(policy_path, model, meta, [t.heights for t in targets], batch, seed=seed, device=device,
                            relax=relax)
        batch_single_s = one_batch(policy_path, model, meta, [targets[0].heights], batch, seed=seed, device=device,
                                   relax=relax)[0]["total_s"]
    rows = []
    for i, (t, path, row) in enumerate(zip(targets, paths, shot["rows"])):
        entry = {"name": t.name, "family": t.family, "target": str(path), "one_shot_error": row["error"],
                 "one_shot_design": row["design"], "converged": row["converged"]}
        if library is not None:
            genomes, errors, _ = near[i]
            entry.update(library_error=float(errors[0]), library_design=genome_to_pattern(genomes[0]).to_dict())
        if batched is not None:
            b = batched[i]
            entry.update(batch_error=b["error"], batch_design=b["design"], batch_source=b["source"],
                         batch_sheets=b["sheets"])
        if refine_sheets:
            found = refine(out / "refine" / t.name, str(path), model, meta, budget=refine_sheets, seed=seed,
                           device=device, relax=relax, resume=resume and (out / "refine" / t.name).exists(),
                           progress=progress, label=f"refine {t.name}", policy_path=policy_path,
                           nearest=None if library is None else near[i][0],
                           nearest_tops=None if library is None else near[i][2],
                           masks=None if decodes is None else decodes[i])
            best = found["designs"][found["best_trial"]]
            entry.update(refined_error=found["best_error"], refined_design={f: best[f] for f in ("top", "bottom")},
                         refine_sheets=found["evaluations"], policy_error_in_search=found["policy_error"])
        rows.append(entry)
    summary = {"policy": str(policy_path), "held_out": held, "scoring": ALIGN, "refine_sheets": refine_sheets,
               "refine_starts": ["policy"] + (["library"] if library is not None else [])
               + (["masks"] if decodes is not None else []),
               "seed": seed, "sheet": shot["sheet"], "device": device, "rows": rows,
               "one_shot": _stats([r["one_shot_error"] for r in rows], rows),
               "one_shot_batch_s": shot["policy_s"] + shot["simulate_s"], "one_shot_policy_s": shot["policy_s"],
               "one_shot_single_s": single_s}
    if refine_sheets:
        summary["refined"] = _stats([r["refined_error"] for r in rows], rows)
    if batched is not None:
        summary.update(batch=_stats([r["batch_error"] for r in rows], rows), batch_sheets=batch,
                       batch_single_s=batch_single_s)
    if library is not None:
        summary.update(library=_stats([r["library_error"] for r in rows], rows), library_path=str(library),
                       library_s=library_s, library_designs=len(library_arrays(library)[1]),
                       library_distilled=distilled_count(policy_path))
    (out / "held_out.json").write_text(json.dumps(summary, indent=1))
    (out / "held_out.md").write_text(held_out_markdown(summary))
    from sim.fibers import FiberPattern

    from .plots import target_rows

    n = meta["diameter_voxels"]
    tops, errors = [[r["top"] for r in shot["rows"]]], [[r["one_shot_error"] for r in rows]]
    patterns = [[FiberPattern.from_dict(r["one_shot_design"], n) for r in rows]]
    if batched is not None:  # a library design's shape is in the library: simulate the few that won, together
        won = [i for i, b in enumerate(batched) if b["top"] is None]
        again = simulate([batched[i]["design"] for i in won], spec=_sheet(meta), config=relax,
                         device=device).top if won else []
        redone = dict(zip(won, again))
        tops.append([redone.get(i, b["top"]) for i, b in enumerate(batched)])
        errors.append([r["batch_error"] for r in rows])
        patterns.append([FiberPattern.from_dict(r["batch_design"], n) for r in rows])
    if refine_sheets:
        tops.append([np.load(out / "refine" / t.name / "best_heights.npz")["heights"][0] for t in targets])
        errors.append([r["refined_error"] for r in rows])
        patterns.append([FiberPattern.from_dict(r["refined_design"], n) for r in rows])
    columns = ["one-shot"] + ([f"best of {batch}"] if batched is not None else []) \
        + ([f"policy + {refine_sheets} sheets"] if refine_sheets else [])
    target_rows(out / "held_out.png", [t.heights for t in targets], tops, [t.name for t in targets], columns, errors,
                patterns)
    return summary


def _stats(errors, rows) -> dict:
    errors = np.asarray(errors, float)
    by_family = {}
    for row, err in zip(rows, errors):
        by_family.setdefault(row["family"], []).append(err)
    return {"mean_error": float(errors.mean()), "median_error": float(np.median(errors)),
            "by_family": {f: float(np.mean(v)) for f, v in by_family.items()}}


def held_out_markdown(summary: dict) -> str:
    refined, lib = summary["refine_sheets"], "library" in summary
    columns = [("one-shot", "one_shot_error", "one_shot")]
    columns += [("library's nearest", "library_error", "library")] if lib else []
    if "batch" in summary:
        columns.append((f"best of one batch of {summary['batch_sheets']}", "batch_error", "batch"))
    columns += [(f"policy + {refined} sheets", "refined_error", "refined")] if refined else []
    lines = [f"# Held-out targets ({len(summary['rows'])}, scored with offset and tilt removed)", "",
             "| target | " + " | ".join(c[0] for c in columns) + " |", "|---|" + "---|" * len(columns)]
    for r in summary["rows"]:
        lines.append(f"| {r['name']} | " + " | ".join(f"{r[c[1]]:.2%}" for c in columns) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{summary[c[2]]['mean_error']:.2%}**" for c in columns) + " |")
    lines += ["", f"One-shot: {summary['one_shot_single_s']:.2f} s for one design with its simulation; "
                  f"{summary['one_shot_batch_s']:.2f} s for all {len(summary['rows'])} as one batch."]
    if "batch" in summary:
        lines.append(f"One batch: {summary['batch_single_s']:.2f} s for one target's {summary['batch_sheets']} "
                     "candidates with their simulation, the library's nearest among them.")
    if lib:
        size = f"the {summary['library_designs']:,} designs" if "library_designs" in summary else "the designs"
        distilled = summary.get("library_distilled", 0)
        lines.append(f"Library: the design among {size} of {summary['library_path']}"
                     + (f" ({distilled} of them distilled from the search)" if distilled else "")
                     + f" whose settled shape is nearest the target, {summary['library_s'] * 1e3:.0f} ms a target, "
                     "nothing simulated.")
    return "\n".join(lines) + "\n"


class ModelCard:
    """The JSON card beside a policy (model_seed{s}.card.json), and the evaluation it reports: the held-out set
    for a policy trained on the distribution, its own target for one trained on a single target."""

    def __init__(self, out: Path, seed: int, target, k: int, config, spec: SheetSpec, relax: RelaxConfig,
                 device: str, meta: dict, plan: dict):
        self.out, self.seed, self.target, self.k, self.config = out, seed, target, k, config
        self.spec, self.relax, self.device, self.meta, self.plan = spec, relax, device, meta, plan
        from envs.targets import TargetDistribution

        self.drawn = isinstance(target, TargetDistribution)
        self._targets = None

    def policy_meta(self) -> dict:
        return {"algo": self.config.algo, "policy_net": self.config.policy_net, "reward": self.config.reward,
                "action": self.config.action, "fibers_per_face": self.k,
                "diameter_voxels": self.spec.diameter_voxels, "sheet": self.spec.to_dict()}

    def targets(self) -> list:
        if self._targets is None:
            if self.drawn:
                from envs.held_out import held_out_set

                self._targets = held_out_set(self.spec, per_family=self.config.held_out_per_family,
                                             seed=self.config.held_out_seed, fibers_per_face=self.k,
                                             relax=self.relax, device=self.device)
            else:
                self._targets = [self.target]
        return self._targets

    def evaluate(self, model) -> dict:
        """One-shot errors of the current policy; {"summary": {...}, "rows": [...]}."""
        targets = self.targets()
        shot = one_shot(model, self.policy_meta(), [getattr(t, "heights", t) for t in targets], device=self.device,
                        relax=self.relax)
        errors = np.array([r["error"] for r in shot["rows"]])
        rows = [{"name": getattr(t, "name", str(t)), "family": getattr(t, "family", "target"), "error": float(e)}
                for t, e in zip(targets, errors)]
        summary = {"what": "held_out" if self.drawn else "target", **_stats(errors, rows), "targets": len(rows),
                   "one_shot_s": (shot["policy_s"] + shot["simulate_s"]) / len(rows)}
        self.last = {"summary": summary, "rows": rows}
        return self.last

    def write(self, state: dict):
        from envs.held_out import describe

        from .run import package_version

        c, last = self.config, getattr(self, "last", None)
        card = {**self.policy_meta(), "model": f"model_seed{self.seed}.zip",
                "status": "complete" if state["rollouts"] >= self.plan["rollouts"] else "training",
                "target": self.meta["target"], "scoring": self.meta["scoring"],
                "distribution": self.target.describe() if self.drawn else None,
                "sheets_seen": {"training": state["sheets"],
                                "imitation": state["imitation"]["sheets"] if state.get("imitation") else 0,
                                "distribution_pool": c.pool_size if self.drawn else 0,
                                "evaluation": sum(e["targets"] for e in state["evals"])},
                "training": {"seed": self.seed, "budget": self.meta["budget"], "rollouts": state["rollouts"],
                             **{k: self.plan[k] for k in ("num_envs", "episodes_per_rollout", "sheets_per_rollout")},
                             "settings": c.to_dict(), "wall_s": state["train_s"], "device": self.device},
                "held_out": describe(c.held_out_per_family, c.held_out_seed) if self.drawn else None,
                "imitation": state.get("imitation"), "masks": state.get("masks"),
                "evaluation": last, "evaluations": state["evals"], "version": package_version(),
                "written": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        path = card_path(self.out / f"model_seed{self.seed}.zip")
        tmp = path.with_name(path.name + ".partial")
        tmp.write_text(json.dumps(card, indent=1))
        tmp.replace(path)
