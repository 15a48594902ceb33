"""Amortized design on a GPU: train a policy on the target distribution, then measure it on the held-out set
against the default optimizer (memetic) run from scratch.

    python bench/rl_study.py --device cuda --out DIR --work /tmp/rl --until scratch   # ~6 min on an H100
    python bench/rl_study.py --device cuda --out DIR --work /tmp/rl --deadline-s 540  # the rest, ~9 min
    python bench/rl_study.py --smoke --out DIR                                         # tiny, a CPU in minutes

DIR gets at most 9 flat files, each written as soon as its part is done (held_out.json after every target):
info.json, rank.json, scratch.json, ablation.json, main.json, held_out.json, main_curve.png, tb.tgz (the
TensorBoard logs and model cards of every training run, packed once training is over) and table.md. A part
whose JSON is already in DIR is skipped, so a study can be split over several calls (``--until PART`` ends a
call after that part). The run folders (checkpoints, policies, the searches' folders) go to --work (default
DIR/work), which may be left behind; the held-out part needs the policy the main part left there.
With --deadline-s the kept policy trains on only as far as leaves --held-out-allowance-s (120) before that
many seconds from the start (at the rate its ablation run had; main.json says if it was cut; with
--imitation the demonstrations, the imitation and the mask net are cut to fit as well), the held-out part
starts no target past it, and the table covers the targets done; the targets are taken one of each family at a
time, so a cut keeps every family. A training too long for one call goes on over several: a later call with
--train-on and the same --work (on the same machine) trains the cut policy on from its checkpoint to --sheets
or its own deadline, and rewrites main.json.

Parts:

1. ``rank``: the same random designs on the study's sheet (25 voxels) and on the paper's (50), their errors
   against each sheet's saddle and monkey saddle, and the Spearman correlation of the two sheets' errors:
   whether the small sheet ranks designs as the paper's does.
2. ``scratch``: the memetic search from scratch on every held-out target, at ``--refine`` sheets (the
   refinement's settings, no policy) and at ``--search`` sheets (the default of ``fibersheet evolve``:
   generations of 48). It does not depend on the policy, so all of its searches run once, in lockstep.
3. ``ablation``: PPO with the CNN policy for reward final/delta x action box/discrete, ``--ablation-sheets``
   each; every policy's one-shot error on a validation set drawn from the training distribution (never the
   held-out set, which only measures). The best is kept.
4. ``main``: the kept policy trained on to ``--sheets`` (the same run resumed with the larger budget; with
   ``--imitation``, a fresh run that first imitates demonstrations), its held-out error every ``--eval-every``
   sheets; TensorBoard in the run's tb/, episode error and held-out error against sheets simulated also
   drawn to DIR/main_curve.png.
5. ``held_out``: on every held-out target, the one-shot policy (error; time per design with its simulation,
   one target alone) and the policy plus ``--refine`` sheets of the memetic search, beside the ``scratch``
   part's searches.

The last lines printed are the table.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.held_out import held_out_set  # noqa: E402
from envs.targets import TargetDistribution, random_designs  # noqa: E402
from optim import amortized  # noqa: E402
from optim.amortized import (  # noqa: E402
    mask_designs,
    nearest_designs,
    one_batch,
    one_shot,
    refine,
    refine_library,
    refine_population,
    start_shares,
)
from optim.imitation import ImitationConfig  # noqa: E402
from optim.lockstep import call_all, generation, start_groups, worker_count  # noqa: E402
from optim.masks import MaskConfig  # noqa: E402
from optim.memetic import MemeticConfig  # noqa: E402
from optim.policy import load_policy  # noqa: E402
from optim.rl import RLConfig, train  # noqa: E402
from sim import RelaxConfig, SheetSpec, simulate  # noqa: E402
from sim.fibers import FiberPattern  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402
from sim.targets import alignment_for, load_target, monkey_saddle, saddle  # noqa: E402

K = 5  # fibers per face, as the distribution's designs have
PARTS = ("rank", "scratch", "ablation", "main", "held_out")


def device_name(device: str) -> str:
    if device.startswith("cuda"):
        import warp as wp

        first = device.split(",")[0]
        return wp.get_device("cuda:0" if first in ("cuda", "cuda:all") else first).name
    return f"CPU: {platform.processor() or platform.machine()}"


def write(out: Path, name: str, obj):
    (out / f"{name}.json").write_text(json.dumps(obj, indent=1))


def rank_check(args, spec: SheetSpec, big: SheetSpec) -> dict:
    """Errors of the same designs on the two sheets (endpoints scaled from the big grid), their rank agreement."""
    from scipy.stats import spearmanr

    n, m = spec.diameter_voxels, big.diameter_voxels
    designs = random_designs(np.random.default_rng(31337), args.rank_designs, K, m)
    small = [FiberPattern(*(tuple(tuple(int(round(v * (n - 1) / (m - 1))) for v in f) for f in face)
                            for face in (d.top, d.bottom))) for d in designs]
    t0 = time.perf_counter()
    runs = {m: simulate(designs, spec=big, device=args.device), n: simulate(small, spec=spec, device=args.device)}
    out = {"designs": len(designs), "diameters": [n, m], "sim_s": time.perf_counter() - t0}
    ok = np.all([r.converged & ~r.diverged for r in runs.values()], axis=0)
    for name, make in (("saddle", saddle), ("monkey_saddle", monkey_saddle)):
        errors = {d: simulation_error(runs[d].top[ok], make(s, device=args.device))
                  for d, s in ((m, big), (n, spec))}
        rho = spearmanr(errors[n], errors[m]).statistic
        best = max(1, len(errors[m]) // 10)
        overlap = len(set(np.argsort(errors[n])[:best]) & set(np.argsort(errors[m])[:best])) / best
        out[name] = {"spearman": float(rho), "top_decile_overlap": overlap, "settled_on_both": int(ok.sum()),
                     f"errors_{n}": errors[n].tolist(), f"errors_{m}": errors[m].tolist()}
    return out


def ablation(args, spec: SheetSpec, folder: Path) -> dict:
    """Each reward x action at the same sheet budget; selection on a validation draw of the training families."""
    dist = TargetDistribution(spec=spec, fibers_per_face=K, pool_size=args.pool_size, device=args.device)
    validation = dist.held_out(args.validation, seed=99)
    rows = {}
    for reward in ("final", "delta"):
        for action in ("box", "discrete"):
            name = f"{reward}-{action}"
            # delta simulates every fiber: ten times the sheets an episode, so fewer envs keep several updates
            envs = args.envs if reward == "final" else max(1, args.envs // 8)
            config = RLConfig(reward=reward, action=action, num_envs=envs, episodes_per_rollout=1,
                              pool_size=args.pool_size, checkpoint_every=args.checkpoint_every,
                              eval_every=args.eval_every, held_out_per_family=args.per_family)
            t0 = time.perf_counter()
            train(folder / name, "distribution", budget=args.ablation_sheets, config=config, spec=spec,
                  device=args.device, resume=(folder / name).exists(), progress=not args.quiet, label=name)
            model, meta = load_policy(folder / name / "model_seed0.zip")
            shot = one_shot(model, meta, validation, device=args.device)
            errors = [r["error"] for r in shot["rows"]]
            card = json.loads((folder / name / "model_seed0.card.json").read_text())
            rows[name] = {"config": config.to_dict(), "wall_s": time.perf_counter() - t0,
                          "sheets": card["sheets_seen"]["training"], "validation_error": float(np.mean(errors)),
                          "validation_errors": errors,
                          "held_out_error": card["evaluation"]["summary"]["mean_error"]}
            print(f"{name}: validation one-shot {rows[name]['validation_error']:.2%} after {rows[name]['sheets']} "
                  f"sheets in {rows[name]['wall_s']:.0f} s", flush=True)
    best, why = pick(rows)
    return {"rows": rows, "kept": best, "why": why, "validation_targets": args.validation}


DEFAULT = "final-box"  # the most episodes per sheet: one simulation an episode


def share_time(left: float, rate: float, imitation: int) -> tuple[int, dict, int]:
    """(demonstrations, time limits of the imitation and the mask net in seconds, RL sheets) that fit ``left``
    seconds, with ``rate`` the kept configuration's sheets per second in the ablation (simulation and PPO
    updates, so the demonstrations, simulated alone in large batches, take less). The demonstrations get at
    most a third of the time; imitation, the mask net and reinforcement learning share the rest 3 : 2 : 5."""
    demos = max(1, min(imitation, int(left / 3 * rate)))
    rest = max(0.0, left - demos / rate)
    limits = {"imitation": max(1.0, 0.3 * rest), "masks": max(1.0, 0.2 * rest)}
    return demos, limits, max(1, int(0.5 * rest * rate))


def train_on(args, folder: Path) -> dict | None:
    """With --train-on, the main part's earlier main.json, whose training a deadline cut and which now trains
    on from its checkpoint in ``folder``; None when there is nothing to train on (no --train-on, or the main
    part not run yet). Fails, naming what is missing, when the checkpoint is not there."""
    path = args.out / "main.json"
    if not args.train_on or not path.exists():
        return None
    earlier = json.loads(path.read_text())
    if earlier["sheets"]["training"] >= args.sheets:
        print(f"--train-on: the kept policy has trained on {earlier['sheets']['training']} sheets already, "
              f"--sheets is {args.sheets}: nothing to train", flush=True)
        return None
    if not (folder / "checkpoint_seed0.pkl").exists():
        raise SystemExit(f"error: --train-on needs the main part's checkpoint {folder / 'checkpoint_seed0.pkl'}, "
                         f"which is not there: --work must be the folder of the call that wrote {path}")
    return earlier


def phases(card: dict) -> dict:
    """How far the imitation and the mask net got (epochs, and whether their time limit stopped them)."""
    return {name: {"epochs": len(card[name]["epochs"]), "time_limited": card[name].get("time_limited", False),
                   "wall_s": card[name].get("wall_s"), "demonstrations_s": card[name].get("demonstrations_s")}
            for name in ("imitation", "masks") if card.get(name) and "epochs" in card[name]}


def pick(rows: dict) -> tuple[str, str]:
    """The configuration with the lowest validation error, if it beats the default by more than twice the
    standard error of their paired difference over the validation targets; else the default, which sees ten
    times the episodes of a delta-reward run for the same sheets."""
    best = min(rows, key=lambda r: rows[r]["validation_error"])
    if best == DEFAULT:
        return best, "lowest validation error"
    diff = np.asarray(rows[DEFAULT]["validation_errors"]) - np.asarray(rows[best]["validation_errors"])
    se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("inf")
    if diff.mean() > 2 * se:
        return best, f"beats {DEFAULT} by {diff.mean():.2%} (2 standard errors: {2 * se:.2%})"
    return DEFAULT, f"{best} was lower by {diff.mean():.2%}, within 2 standard errors ({2 * se:.2%}): kept {DEFAULT}"


def pack_logs(runs: list[Path], path: Path):
    """These training runs' TensorBoard logs, model cards, configs and histories in one archive."""
    import tarfile

    with tarfile.open(path, "w:gz") as tar:
        for run in runs:
            for item in [run / "tb", *run.glob("*.card.json"), run / "config.json", run / "history.json"]:
                if item.exists():
                    tar.add(item, arcname=f"{run.name}/{item.name}")


def curve(folder: Path, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = json.loads((folder / "history.json").read_text())
    card = json.loads((folder / "model_seed0.card.json").read_text())
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot([r["evaluations"] for r in history], [100 * r["mean_error"] for r in history], label="episode error "
            "(mean of a rollout: the training distribution, the stochastic policy, the literal Eq. 1)")
    evals = card["evaluations"]
    ax.plot([e["sheets"] for e in evals], [100 * e["mean_error"] for e in evals], "o-",
            label="held-out error (one-shot, deterministic, offset and tilt removed)")
    ax.set_xlabel("simulated sheets")
    ax.set_ylabel("error (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def held_out_targets(args, spec: SheetSpec, work: Path) -> tuple[list, list[str]]:
    """The held-out set, one of each family at a time (saddle-0, monkey_saddle-0, ..., saddle-1, ...: a cut
    keeps every family), and each target saved as a .npy, as a user gives one."""
    targets = held_out_set(spec, per_family=args.per_family, fibers_per_face=K, device=args.device)
    targets = sorted(targets, key=lambda t: int(t.name.rsplit("-", 1)[1]))
    (work / "held_out" / "targets").mkdir(parents=True, exist_ok=True)
    paths = []
    for t in targets:
        paths.append(str(work / "held_out" / "targets" / f"{t.name}.npy"))
        np.save(paths[-1], t.heights)
    return targets, paths


def scratch_part(args, spec: SheetSpec, work: Path) -> dict:
    """The memetic search from scratch on every held-out target: at ``--search`` sheets (the default of
    ``fibersheet evolve``: generations of 48) and at ``--refine`` sheets (the refinement's settings, without
    the policy). It does not depend on the policy, so it runs once, every search in lockstep (one simulated
    batch a generation; ``optim.lockstep``), each scored as ``evolve`` scores a .npy target."""
    relax = RelaxConfig()
    targets, paths = held_out_targets(args, spec, work)
    searches = []
    for t, path in zip(targets, paths):
        top = load_target(path, spec, relax, args.device)
        for label, budget, pop in (("scratch_short", args.refine, refine_population(args.refine)),
                                   ("scratch", args.search, 48)):
            config = MemeticConfig(fibers_per_face=K, population=pop, generations=10**6, trials=1, seed=0)
            searches.append({"target": t.name, "label": label, "budget": budget, "top": top,
                             "align": alignment_for(path), "config": config})
    groups = start_groups(searches, worker_count(args.workers, len(searches)), spec.diameter_voxels)
    t0, timing, generations = time.perf_counter(), {"sim_s": 0.0}, 0
    while generation(groups, spec.diameter_voxels, args.device, timing, relax) is not None:
        generations += 1
    results = [r for got in call_all(groups, "results") for r in got]
    for g in groups:
        g.close()
    rows = {}
    for search, (history, best, evaluations, _) in zip(searches, results):
        row, label = rows.setdefault(search["target"], {}), search["label"]
        row.update({label: best, f"{label}_sheets": evaluations})
        if label == "scratch":  # the default search stopped at about --refine sheets: its first generations
            early = [r for r in history if r["evaluations"] <= args.refine]
            row["scratch_prefix"] = min(r["best_error"] for r in early) if early else None
            row["scratch_prefix_sheets"] = max(r["evaluations"] for r in early) if early else 0
    wall = time.perf_counter() - t0
    print(f"scratch: {len(searches)} searches in lockstep, {generations} generations, {wall:.0f} s "
          f"(simulator {timing['sim_s']:.0f} s)", flush=True)
    return {"rows": rows, "wall_s": wall, "sim_s": timing["sim_s"], "workers": len(groups),
            "searches": len(searches), "search": args.search, "refine": args.refine}


def held_out_part(args, spec: SheetSpec, policy: Path, out: Path, work: Path, study: dict, started: float,
                  scratch: dict):
    model, meta = load_policy(policy)
    targets, paths = held_out_targets(args, spec, work)
    folder = work / "held_out"
    if args.refine_known is not None:  # a variant of the refinement: its own folders, not a resume of the default's
        amortized.REFINE_KNOWN = args.refine_known
        folder = work / f"held_out_known{args.refine_known}"
    t0 = time.perf_counter()
    shot = one_shot(model, meta, [t.heights for t in targets], device=args.device)
    batch_s = time.perf_counter() - t0
    singles = []
    for t in targets[:3]:  # one design at a time, as a user asks for it (warm: the batch compiled everything)
        t1 = time.perf_counter()
        one_shot(model, meta, [t.heights], device=args.device)
        singles.append(time.perf_counter() - t1)
    study.update(one_shot_batch_s=batch_s, one_shot_single_s=singles, rows=[])
    # The best of one batch of candidates a target (``optim.amortized.one_batch``), all targets' batches simulated
    # together; then one target's alone, as a user asks for it, timed.
    batched = one_batch(policy, model, meta, [t.heights for t in targets], args.batch, device=args.device) \
        if args.batch > 1 else None
    if batched is not None:
        study["batch_single_s"] = [one_batch(policy, model, meta, [t.heights], args.batch, device=args.device)[0]
                                   ["total_s"] for t in targets[:3]]
    population = refine_population(args.refine)
    # The imitation's demonstrations, if any: each target's nearest shapes, nothing simulated.
    t0 = time.perf_counter()
    shares = start_shares(population, True, True)
    near = nearest_designs(policy, model, meta, [t.heights for t in targets], refine_library(population),
                           device=args.device)
    if near is not None:
        study["library_s"] = (time.perf_counter() - t0) / len(targets)
    # The mask net's decodes, if it has one (train --imitation trains it on the same demonstrations).
    decodes = mask_designs(policy, meta, [t.heights for t in targets], shares["masks"], 0)
    study["starts"] = ["policy"] + (["library"] if near is not None else []) + (["masks"] if decodes else [])
    for t, path, row in zip(targets, paths, shot["rows"]):
        if args.deadline_s and time.perf_counter() - started > args.deadline_s:
            study["cut"] = f"stopped at the deadline ({args.deadline_s} s) after {len(study['rows'])} targets"
            break
        i = len(study["rows"])
        entry = {"name": t.name, "family": t.family, "one_shot": row["error"]}
        if near is not None:
            entry["library"] = float(near[i][1][0])
            entry["either"] = min(entry["library"], entry["one_shot"])
        if batched is not None:
            entry.update(batch=batched[i]["error"], batch_source=batched[i]["source"],
                         batch_sheets=batched[i]["sheets"])
        t1 = time.perf_counter()
        found = refine(folder / "refine" / t.name, path, model, meta, budget=args.refine, device=args.device,
                       resume=(folder / "refine" / t.name).exists(), progress=False,
                       nearest=None if near is None else near[i][0], nearest_tops=None if near is None else near[i][2],
                       masks=None if decodes is None else decodes[i])
        entry.update(refined=found["best_error"], refined_s=time.perf_counter() - t1,
                     policy_in_search=found["policy_error"])
        entry.update(scratch["rows"][t.name])
        study["rows"].append(entry)
        write(out, "held_out", study)
        print(f"{t.name}: one-shot {entry['one_shot']:.2%}, +{args.refine} {entry['refined']:.2%}, memetic "
              f"{args.refine} {entry['scratch_short']:.2%}, memetic {args.search} {entry['scratch']:.2%}", flush=True)


def table(study: dict, args) -> str:
    rows = study["rows"]
    if not rows:
        return f"no held-out target was done: {study.get('cut', 'none ran')}"
    unseen = [r for r in rows if r["family"] in ("cylinder", "twist", "two_saddles")]

    def stat(key, among=rows, how=np.mean):
        values = [r[key] for r in among if r.get(key) is not None]
        return float(how(values)) if values else float("nan")

    single = float(np.median(study["one_shot_single_s"]))
    prefix = rows[0].get("scratch_prefix_sheets", 0)
    cut = f"; {study['cut']}" if "cut" in study else ""
    lines = [f"held-out targets: {len(rows)} ({len(unseen)} of kinds never in training), "
             f"{study['diameter']}-voxel sheet, {study['device_name']}{cut}", "",
             "| method | sheets per target | mean error | median | unseen kinds | time per design |",
             "|---|---|---|---|---|---|"]
    for label, key, sheets, seconds in (
            ("policy, one-shot", "one_shot", 1, f"{single:.2f} s"),
            *([("the library's nearest design (the demonstrations)", "library", 0,
                f"{study['library_s']:.2f} s"),
               ("the better of the two", "either", 1, f"{single + study['library_s']:.2f} s")]
              if "library_s" in study else []),
            *([(f"the best of one batch of {args.batch} (the policy's design and samples, the textbook layouts, "
                "the mask net's decodes, the library's designs crossed) and the library's nearest", "batch",
                args.batch,
                f"{np.median(study['batch_single_s']):.2f} s")] if "batch_single_s" in study else []),
            (f"policy + {args.refine} sheets of memetic", "refined", args.refine, f"{stat('refined_s'):.1f} s"),
            (f"memetic from scratch, {args.refine} sheets (the refinement's settings)", "scratch_short", args.refine,
             "in lockstep"),
            *([(f"memetic from scratch, its first {prefix} sheets (evolve's settings)", "scratch_prefix", prefix,
                "-")] if prefix else []),
            (f"memetic from scratch, {args.search} sheets (evolve's settings)", "scratch", args.search,
             f"{study['scratch_s']:.1f} s a target, both searches of all targets in lockstep")):
        lines.append(f"| {label} | {sheets} | {stat(key):.2%} | {stat(key, how=np.median):.2%} | "
                     f"{stat(key, unseen):.2%} | {seconds} |")
    ratio = stat("one_shot") / stat("scratch")
    if "batch_single_s" in study:
        lines += ["", f"one batch of {args.batch}: {stat('batch') / stat('scratch'):.2f}x memetic at {args.search} "
                      f"in {np.median(study['batch_single_s']):.2f} s a target"]
    refined, scratch = stat("refined"), stat("scratch")
    lines += ["", f"goals: one-shot within 1.5x of memetic at {args.search}: {ratio:.2f}x "
                  f"({'met' if ratio <= 1.5 else 'not met'}); policy + {args.refine} at least as good: "
                  f"{refined:.2%} vs {scratch:.2%} ({'met' if refined <= scratch else 'not met'}); one-shot under "
                  f"1 s: {single:.2f} s ({'met' if single < 1 else 'not met'})"]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--diameter", type=int, default=25, help="the study's sheet (default 25)")
    ap.add_argument("--reference-diameter", type=int, default=50, help="the sheet it is ranked against (50)")
    ap.add_argument("--rank-designs", type=int, default=256)
    ap.add_argument("--envs", type=int, default=512, help="episodes side by side (final reward; delta: an 8th)")
    ap.add_argument("--pool-size", type=int, default=512)
    ap.add_argument("--ablation-sheets", type=int, default=10_000)
    ap.add_argument("--sheets", type=int, default=100_000, help="the kept policy's training, in all")
    ap.add_argument("--eval-every", type=int, default=5_000)
    ap.add_argument("--checkpoint-every", type=int, default=10_000)
    ap.add_argument("--validation", type=int, default=24)
    ap.add_argument("--per-family", type=int, default=2, help="held-out targets per family (6 families)")
    ap.add_argument("--refine", type=int, default=100)
    ap.add_argument("--refine-known", type=int, default=None,
                    help="the library's nearest designs a refinement starts from as known designs (default: "
                         "optim.amortized.REFINE_KNOWN; 0: the library's share simulated again, as before); the "
                         "held-out refinements then go to WORK/held_out_known{N}")
    ap.add_argument("--batch", type=int, default=64, help="the one-batch design's sheets a target (1: none)")
    ap.add_argument("--search", type=int, default=2400)
    ap.add_argument("--work", type=Path, help="run folders (default OUT/work)")
    ap.add_argument("--deadline-s", type=float, default=0,
                    help="start no held-out target after this many seconds, and train the kept policy on only as far "
                         "as leaves --held-out-allowance-s before it")
    ap.add_argument("--held-out-allowance-s", type=float, default=120)
    ap.add_argument("--imitation", type=int, default=0,
                    help="train the kept configuration afresh, first imitating this many simulated random designs")
    ap.add_argument("--imitation-epochs", type=int, default=20)
    ap.add_argument("--mask-epochs", type=int, help="with --imitation: the mask net's (default: by its steps; 0: none)")
    ap.add_argument("--mask-batch", type=int, default=32,
                    help="with --imitation: the mask net's demonstrations per step (32 suits a few thousand)")
    ap.add_argument("--workers", type=int, default=-1,
                    help="processes for the from-scratch searches' host work (default: the cores less two)")
    ap.add_argument("--train-on", action="store_true",
                    help="train the kept policy on from the checkpoint in --work to --sheets (or the deadline), though "
                         "main.json is written: a training longer than one call spread over several")
    ap.add_argument("--until", choices=PARTS, default=PARTS[-1],
                    help="stop after this part (each part's JSON in --out is kept, and a later run skips it)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--smoke", action="store_true", help="everything tiny: 15- against 25-voxel sheets, tens of sheets")
    args = ap.parse_args()
    if args.smoke:
        for key, value in dict(diameter=15, reference_diameter=25, rank_designs=6, envs=8, pool_size=8,
                               ablation_sheets=16, sheets=24, eval_every=8, checkpoint_every=8, validation=3,
                               per_family=1, refine=10, search=48, batch=8).items():
            setattr(args, key, value)
    args.out.mkdir(parents=True, exist_ok=True)
    args.work = args.work or args.out / "work"
    args.work.mkdir(parents=True, exist_ok=True)
    spec, big = SheetSpec(diameter_voxels=args.diameter), SheetSpec(diameter_voxels=args.reference_diameter)
    info = {"device": args.device, "device_name": device_name(args.device), "diameter": args.diameter,
            "args": {k: str(v) for k, v in vars(args).items()}, "relax": RelaxConfig().to_dict()}
    write(args.out, "info", info)
    print(f"rl_study on {info['device_name']}: {args.diameter}-voxel sheet, {args.ablation_sheets} sheets x 4 "
          f"configurations, kept one to {args.sheets}, {6 * args.per_family} held-out targets", flush=True)
    started = time.perf_counter()
    parts = {}
    if not (args.out / "rank.json").exists():
        write(args.out, "rank", rank_check(args, spec, big))
    parts["rank"] = json.loads((args.out / "rank.json").read_text())
    if args.until == "rank":
        return
    if not (args.out / "scratch.json").exists():
        write(args.out, "scratch", scratch_part(args, spec, args.work))
    parts["scratch"] = json.loads((args.out / "scratch.json").read_text())
    if args.until == "scratch":
        return
    t0 = time.perf_counter()
    if not (args.out / "ablation.json").exists():
        found = ablation(args, spec, args.work / "ablation")
        write(args.out, "ablation", {**found, "wall_s": time.perf_counter() - t0})
    parts["ablation"] = json.loads((args.out / "ablation.json").read_text())
    kept = parts["ablation"]["kept"]
    if args.until == "ablation":
        return
    # With --imitation the kept configuration trains afresh (the ablation's policy did not start by imitation).
    folder = args.work / (f"{kept}-imitation" if args.imitation else f"ablation/{kept}")
    t0 = time.perf_counter()
    earlier = train_on(args, folder)
    if earlier is not None or not (args.out / "main.json").exists():
        config = RLConfig(**parts["ablation"]["rows"][kept]["config"])
        sheets, note, limits = args.sheets, None, {}
        demos = args.imitation
        if earlier is not None:  # the phases before RL are done: the same settings, so the run resumes
            saved = json.loads((folder / "config.json").read_text())
            demos = saved["imitation"]["sheets"] if saved.get("imitation") else 0
        if args.deadline_s:  # what the kept configuration's ablation run took says how far the time left goes
            row = parts["ablation"]["rows"][kept]
            rate = row["sheets"] / row["wall_s"]
            left = max(0.0, args.deadline_s - (time.perf_counter() - started) - args.held_out_allowance_s)
            if earlier is not None:
                affordable = earlier["sheets"]["training"] + int(left * rate)
            elif args.imitation:
                demos, limits, affordable = share_time(left, rate, args.imitation)
            else:
                affordable = row["sheets"] + int(left * rate)
            cuts = []
            if demos < args.imitation:
                cuts.append(f"--imitation {args.imitation} cut to {demos}")
            if affordable < sheets:
                cuts.append(f"--sheets {args.sheets} cut to {affordable}")
                sheets = affordable
            if cuts:
                note = f"{' and '.join(cuts)} to leave {args.held_out_allowance_s:.0f} s for the held-out part"
                print(f"warning: {note}", flush=True)
        imitation = (ImitationConfig(sheets=demos, epochs=args.imitation_epochs,
                                     time_limit_s=limits.get("imitation")) if args.imitation else None)
        masks = (MaskConfig(epochs=args.mask_epochs, batch=args.mask_batch, time_limit_s=limits.get("masks"))
                 if args.imitation else None)
        train(folder, "distribution", budget=sheets, config=config, spec=spec, device=args.device, resume=True,
              progress=not args.quiet, label=f"{kept} to {sheets}", imitation=imitation, masks=masks)
        card = json.loads((folder / "model_seed0.card.json").read_text())
        wall = time.perf_counter() - t0 + (earlier["wall_s"] if earlier is not None else 0.0)
        if earlier is not None:
            limits = earlier["time_limits_s"]
        write(args.out, "main", {"kept": kept, "folder": str(folder), "wall_s": wall,
                                 "calls": 1 + (earlier.get("calls", 1) if earlier is not None else 0),
                                 "sheets": card["sheets_seen"], "evaluations": card["evaluations"],
                                 "held_out": card["evaluation"]["summary"], "cut": note, "time_limits_s": limits,
                                 "phases": phases(card)})
        curve(folder, args.out / "main_curve.png")
        ablated = args.work / "ablation"  # absent when ablation.json came from an earlier run
        runs = sorted(p for p in ablated.iterdir() if p.is_dir()) if ablated.exists() else []
        pack_logs(runs + ([folder] if folder not in runs else []), args.out / "tb.tgz")
    if args.until == "main":
        return
    study = {"device_name": info["device_name"], "diameter": args.diameter, "policy": kept,
             "scratch_s": parts["scratch"]["wall_s"] / len(parts["scratch"]["rows"])}
    held_out_part(args, spec, folder / "model_seed0.zip", args.out, args.work, study, started, parts["scratch"])
    study["wall_s"] = time.perf_counter() - started
    write(args.out, "held_out", study)
    r = parts["rank"]
    print(f"rank check ({r['designs']} designs, {r['diameters'][0]} vs {r['diameters'][1]} voxels): Spearman "
          f"saddle {r['saddle']['spearman']:.2f}, monkey saddle {r['monkey_saddle']['spearman']:.2f}")
    print("ablation (validation one-shot error): " + ", ".join(
        f"{k} {v['validation_error']:.2%}" for k, v in parts["ablation"]["rows"].items())
        + f"; kept {kept} ({parts['ablation'].get('why', '')})")
    text = table(study, args)
    (args.out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
