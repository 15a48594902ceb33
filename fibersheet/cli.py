"""The ``fibersheet`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _device(name: str) -> str:
    from sim.devices import resolve_devices

    try:
        resolve_devices(name)
    except ValueError as err:
        raise ValueError(f"--device {name}: {err}") from None
    return name


def check_output_file(path: Path | None, option: str = "--out") -> None:
    """Refuse, before any work, a file that could not be written: its folder missing, or a folder in its place."""
    if path is None:
        return
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a folder; name a file in it")
    if not path.parent.is_dir():
        raise ValueError(f"{option} {path}: no folder {path.parent}; make it first")


DEVICE_HELP = ("cpu (a thread per core), cuda, cuda:N, a list such as cuda:0,cuda:1, or cuda:all; "
               "a batch is split over the devices (default cpu)")


def add_sheet_options(parser, default_diameter: int | str):
    parser.add_argument("--spec", type=Path,
                        help="the sheet as JSON: SheetSpec's fields (voxel_size_m, passive_modulus_pa, active_growth, "
                             "...); fields left out keep their defaults")
    parser.add_argument("--diameter", type=int,
                        help=f"voxels across the disc (default {default_diameter}); a shortcut for diameter_voxels")


def sheet_spec(args, default_diameter: int):
    """The sheet from --spec and --diameter. The command's diameter (--diameter, or its default) fills in for a
    spec file that does not set one, so --quick stays small; a file and a --diameter that disagree are an error."""
    from sim.spec import SheetSpec, load_spec

    diameter = default_diameter if args.diameter is None else args.diameter
    if args.spec is None:
        return SheetSpec(diameter_voxels=diameter)
    spec = load_spec(args.spec, defaults={"diameter_voxels": diameter})
    if args.diameter is not None and spec.diameter_voxels != args.diameter:
        raise ValueError(f"--diameter {args.diameter} disagrees with diameter_voxels {spec.diameter_voxels} in "
                         f"{args.spec}; give only one of them")
    return spec


def relax_config(max_steps: int):
    """The relaxation for --max-steps, or an error in its terms: the command line offers no ramp setting."""
    from sim.spec import RelaxConfig

    ramp = RelaxConfig().ramp_steps
    if max_steps <= ramp:
        raise ValueError(f"--max-steps {max_steps} is too few: the inflation alone ramps up over the first {ramp} "
                         f"steps, and a sheet then takes 1,000 to 5,000 more to settle; give --max-steps {ramp + 1} "
                         "or more (default 30000)")
    return RelaxConfig(max_steps=max_steps)


def read_design(args, path=None):
    """The design file of a command and the sheet it was made for (or the one asked for), said to the user."""
    from sim.designs import read_design_file

    found = read_design_file(path or args.design, args.spec, args.diameter, names=("--diameter", "--spec"))
    sheet = found.sheet
    print(f"sheet: {sheet.diameter_voxels} voxels of {sheet.voxel_size_m * 1e3:g} mm "
          f"({sheet.diameter_voxels * sheet.voxel_size_m * 1e3:.0f} mm across), from {found.source}")
    return found


def warn_fibers(pattern, n: int, what: str, first: int = 0) -> None:
    """A warning for each fiber that cannot act as one (zero length, off the disc)."""
    from sim.fibers import fiber_warnings

    problems = fiber_warnings(pattern, n, first)
    count = len(pattern.top) + len(pattern.bottom)
    if problems:
        print(f"warning: {what}: {len(problems)} of its {count} fibers do nothing a fiber should:", file=sys.stderr)
        for line in problems:
            print(f"warning:   {line}", file=sys.stderr)


def cmd_simulate(args) -> int:
    from tqdm import tqdm

    from sim.plot import save_heights
    from sim.simulate import simulate

    found = read_design(args)
    spec, designs = found.sheet, found.designs
    check_output_file(args.out)
    check_output_file(args.png, "--png")
    if args.out and args.out.suffix != ".npz":  # NumPy would add it, and the file written would not be the one named
        raise ValueError(f"--out {args.out}: the results are an .npz archive; name it NAME.npz")
    config = relax_config(args.max_steps)
    device = _device(args.device)
    with tqdm(total=config.max_steps, desc=f"simulating {len(designs)} sheet(s)", unit="step") as bar:
        def progress(steps, sheets_done):
            bar.update(min(steps, config.max_steps) - bar.n)
            bar.set_postfix(settled=f"{sheets_done}/{len(designs)}")
        result = simulate(designs, spec=spec, config=config, device=device, progress=progress)
    titles = []
    for k in range(len(result)):
        if result.diverged[k]:
            status = "DIVERGED"
        elif result.converged[k]:
            status = f"settled in {result.steps[k]} steps"
        else:
            status = f"NOT settled after {result.steps[k]} steps"
        top = result.top[k]
        span = "" if result.diverged[k] else \
            f", top heights {np.nanmin(top) * 1e3:+.2f} .. {np.nanmax(top) * 1e3:+.2f} mm"
        print(f"sheet {k}: {status}, residual {result.residual[k]:.2e}{span}")
        titles.append(f"sheet {k}: {status}")
    if args.out:
        np.savez_compressed(args.out, heights=result.heights, converged=result.converged,
                            diverged=result.diverged, steps=result.steps, residual=result.residual,
                            materials=result.materials)
        print(f"wrote {args.out}")
    if args.png:
        save_heights(args.png, result.top, titles, result.patterns)
        print(f"wrote {args.png}")
    return 0 if result.converged.all() else 1


QUICK = dict(diameter=25, population=10, generations=10, trials=1)
PAPER = dict(diameter=50, population=20, generations=120, trials=3)
# The batched methods spend the same sheets (the paper's 2,400 a trial; about a minute on a CPU for the
# quick run) in fewer, larger generations: a generation of a few hundred sheets costs a GPU about as much
# time as one sheet.
BATCHED = {"quick": dict(population=16, generations=15), "paper": dict(population=48, generations=50)}


def fibers_per_face(args, n: int) -> int:
    """--fibers-per-face, or the target's default (7 for the monkey saddle, 5 otherwise), checked against the
    n-voxel sheet: n parallel fibers already cover every row of a face, so more than n is a typo, and a run of
    that many fibers a face would only crawl."""
    from optim.methods import paper_fibers

    k = args.fibers_per_face if args.fibers_per_face is not None else paper_fibers(args.target)
    if not 1 <= k <= n:
        raise ValueError(f"--fibers-per-face {k}: a face takes 1 to {n} fibers on the {n}-voxel sheet")
    return k


def cmd_evolve(args) -> int:
    from optim.methods import MASKS_SEARCH, generations_for, make_method, population_for
    from optim.run import check_budget, evolve, run_estimate

    preset = QUICK if args.quick else PAPER
    if args.method in ("memetic", "ngopt"):
        preset = {**preset, **BATCHED["quick" if args.quick else "paper"]}
    pick = lambda name: preset[name] if getattr(args, name) is None else getattr(args, name)  # noqa: E731
    # A budget sets what the preset would guess: the memetic search's generation size, and the generations
    # that spend it (the presets' 50 of 48 would stop a budget of 10,000 at 2,400 sheets).
    if args.budget is not None and args.budget > 0:
        if args.method == "memetic":
            preset = {**preset, "population": population_for(args.budget)}
        preset = {**preset, "generations": generations_for(args.method, pick("population"), args.budget)}
    spec = sheet_spec(args, preset["diameter"])
    k = fibers_per_face(args, spec.diameter_voxels)
    objectives = [o for o in (args.objectives or "").split(",") if o]
    if len(set(objectives)) < len(objectives):
        raise ValueError(f"--objectives {args.objectives}: an objective is named twice")
    if objectives and args.method != "afpo":
        raise ValueError("--objectives applies to --method afpo only")
    if args.no_swaps and args.method != "memetic":
        raise ValueError("--no-swaps applies to --method memetic only")
    if args.shift is not None and args.method != "memetic":
        raise ValueError("--shift applies to --method memetic only")
    if (args.masks is not None or args.decodes is not None) and args.method != "memetic":
        raise ValueError("--masks and --decodes apply to --method memetic only")
    if args.decodes is not None and args.masks is None:
        raise ValueError("--decodes needs --masks: the mask net whose decodes start the search")
    if args.decode_swaps is not None and args.masks is None:
        raise ValueError("--decode-swaps needs --masks: the mask net whose decodes start the search")
    extra = dict(swap=0.0, polish=0.5) if args.no_swaps else {}
    if args.shift is not None:
        extra["shift"] = args.shift
    if args.masks is not None:
        extra.update(MASKS_SEARCH)
    method = make_method(args.method, fibers_per_face=k, population=pick("population"),
                         generations=pick("generations"), trials=pick("trials"), seed=args.seed,
                         objectives=objectives, **extra)
    device = _device(args.device)
    starts = None
    if args.masks is not None:
        from optim.inverse import asked_starts

        population = method.config.population
        starts = asked_starts(args.masks, population, args.seed, args.decodes, args.decode_swaps)
        starts.check(spec.diameter_voxels, k, population)
    # --budget is per trial, as compare's and train's are per seed; evolve() takes the total over trials.
    budget = None if args.budget is None else args.budget * method.config.trials
    check_budget(method, budget)
    print(run_estimate(method, spec, device, budget))
    summary = evolve(args.out, args.target, method, spec, relax_config(args.max_steps),
                     device, resume=args.resume, budget=budget, starts=starts)
    best = summary["designs"][summary["best_trial"]]
    how = "" if "error_eq1" not in best else \
        f" with the offset and tilt to the target removed (the literal Eq. 1: {best['error_eq1']:.2%})"
    print(f"best design: trial {summary['best_trial']}, simulation error {summary['best_error']:.2%}{how} "
          f"after {summary['evaluations']} simulated sheets")
    if summary.get("stopped") == "exact":
        print("stopped early: the design makes the target's own shape, which no other sheet can beat")
    print(f"results in {args.out}/ (best.json, heights.png, fibers.png, error.png, history.csv, tb/)")
    return 0


def cmd_report(args) -> int:
    from optim.report import report

    text = report(args.runs)  # a ReportError (a ValueError) names every folder it cannot read
    check_output_file(args.out)
    print(text)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


def cmd_capture(args) -> int:
    from hardware.capture import CameraError
    from hardware.pipeline import run_capture

    if args.live and (args.baseline or args.inflated):
        raise ValueError("--live captures both from the camera: give it without --baseline and --inflated, or give "
                         "both recordings without --live")
    spec = read_design(args).sheet
    try:
        report = run_capture(args.out, args.design, args.baseline, args.inflated, live=args.live, trial=args.trial,
                             spec=spec, device=_device(args.device))
    except CameraError as exc:  # a RuntimeError; bad designs and markers are ValueErrors, reported by main()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"transfer error {report['transfer_error']:.2%} (without removing the resting tilt: "
          f"{report['transfer_error_raw']:.2%})")
    print(f"results in {args.out}/ (design.json, markers.json, transfer.json, markers.png, heights.png)")
    return 0


def sheets_estimate(sheets: int, n: int, device: str) -> str:
    """About how long ``sheets`` n-voxel sheets take on ``device``, as evolve's estimate reckons."""
    from optim.run import cpu_seconds, gpu_seconds, human_duration
    from sim.devices import resolve_devices, usable_cores

    devices = resolve_devices(device)
    if devices[0].startswith("cuda"):
        return f"typically {human_duration(gpu_seconds(sheets, n, len(devices)))} on {len(devices)} GPU(s)"
    cores = usable_cores()
    line = f"typically {human_duration(cpu_seconds(sheets, n, cores))} on the CPU ({cores} cores)"
    if cpu_seconds(sheets, n, cores) > 1800:
        line += f"; a CUDA GPU takes {human_duration(gpu_seconds(sheets, n))} (--device cuda)"
    return line


def _value(x: float) -> str:
    return f"{x:.4g}"


def cmd_calibrate(args) -> int:
    from hardware.calibrate import CalibrationConfig, calibrate, planned_sheets
    from hardware.captured import read_capture_dir
    from hardware.sheet_params import parse_bounds, parse_fit

    fit, bounds = parse_fit(args.fit), parse_bounds(args.bounds)
    both = sorted({str(p.resolve()) for p in args.captures} & {str(p.resolve()) for p in args.holdout or []})
    if both:
        raise ValueError(f"{', '.join(both)}: both fitted and held out; a held-out capture checks the fit only if "
                         "the fit never saw it")
    captures = [read_capture_dir(p) for p in args.captures]
    holdout = [read_capture_dir(p) for p in args.holdout or []]
    config = CalibrationConfig(population=args.population, generations=args.generations, seed=args.seed)
    device = _device(args.device)
    n = captures[0].sheet.diameter_voxels
    sheets = planned_sheets(config, len(fit), len(captures), len(holdout))
    print(f"fitting {', '.join(fit)} to {len(captures)} capture(s), {len(holdout)} held out: about {sheets:,} "
          f"{n}-voxel sheets to simulate, {sheets_estimate(sheets, n, device)}")
    summary = calibrate(args.out, captures, holdout, fit, bounds, args.spec, config, relax_config(args.max_steps),
                        device, resume=args.resume)
    print("fitted values, ± 1 sigma (calibration.json says how it is estimated):")
    for name, p in summary["fitted"].items():
        span = f"start {_value(p['start'])}, bounds {_value(p['bounds'][0])}..{_value(p['bounds'][1])}"
        if p["identifiable"]:
            print(f"  {name:<20} {_value(p['value'])} ± {p['uncertainty']:.2g} ({p['relative_uncertainty']:.1%})"
                  f"   {span}")
        else:
            print(f"  {name:<20} not identifiable: {p['reason']}; spec.json keeps {_value(p['in_spec'])}   {span}")
    for c in summary["determined_combinations"]:
        print(f"  {c['combination']} = {_value(c['value'])} ± {c['uncertainty']:.2g} ({c['relative_uncertainty']:.1%})")
    errors = summary["transfer_error"]

    def pair(e):
        return " -> ".join("did not settle" if v is None else f"{v:.2%}" for v in (e["before"], e["after"]))

    line = f"transfer error, mean over the fitted captures: {pair(errors['fitted'])}"
    if errors["held_out"]:
        line += f"; held out: {pair(errors['held_out'])}"
    print(line)
    for c in summary["captures"]:
        print(f"  {c['folder']} ({c['role']}): "
              f"{pair({'before': c['transfer_error_before'], 'after': c['transfer_error_after']})}")
    print(f"{summary['sheets_simulated']:,} sheets simulated")
    print(f"results in {args.out}/ (spec.json, calibration.json, heights_*.png, errors.png, search.png); the "
          f"calibrated sheet goes to simulate, evolve, compare and train with --spec {args.out / 'spec.json'}")
    return 0


def cmd_template(args) -> int:
    from hardware.template import segments, write_pdf, write_svg

    found = read_design(args)
    spec, designs = found.sheet, found.designs
    check_output_file(args.out)
    index = found.best if args.index is None else args.index
    if not 0 <= index < len(designs):
        print(f"error: {args.design} holds {len(designs)} design(s); there is no design {index}", file=sys.stderr)
        return 2
    chosen = "its best" if args.index is None and len(designs) > 1 else "design"
    print(f"{args.design}: {chosen} {index} of {len(designs)}")
    # Numbered from 1, as the template labels its fibers.
    warn_fibers(designs[index], spec.diameter_voxels, f"design {index}", first=1)
    if not segments(designs[index], spec)[0]:
        print(f"error: design {index} of {args.design} has no fiber on the disc, so there is nothing to cut or "
              "lay; no template written", file=sys.stderr)
        return 2
    segs = write_svg(args.out, designs[index], spec)
    print(f"wrote {args.out}: {len(segs)} fibers, print at 100 % scale")
    if args.pdf:
        pdf = args.out.with_suffix(".pdf")
        write_pdf(pdf, designs[index], spec)
        print(f"wrote {pdf}")
    return 0


def cmd_train(args) -> int:
    from optim.rl import RLConfig, rollout_plan, train
    from optim.run import cpu_seconds, gpu_seconds, human_duration
    from sim.devices import resolve_devices, usable_cores
    from sim.spec import RelaxConfig

    if args.seeds < 1:
        raise ValueError(f"--seeds must be a positive integer (policies to train), got {args.seeds}")
    spec, device = sheet_spec(args, 50), _device(args.device)
    k = fibers_per_face(args, spec.diameter_voxels)
    config = RLConfig(algo=args.algo, policy_net=args.policy_net, reward=args.reward, action=args.action,
                      num_envs=args.envs, episodes_per_rollout=args.episodes_per_rollout, pool_size=args.pool_size,
                      checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                      held_out_per_family=args.held_out_per_family, policy_device=args.policy_device)
    plan = rollout_plan(args.budget, k, config)
    # Beside training: the distribution's pool, the held-out set's own random designs (4 a family member), and
    # each evaluation of the policy on the held-out set (or on its one target).
    evaluations = 1 + (plan["sheets"] // config.eval_every if config.eval_every else 0)
    per_eval = 6 * config.held_out_per_family if args.target == "distribution" else 1
    extra = config.pool_size + 4 * config.held_out_per_family if args.target == "distribution" else 0
    imitation = None
    if args.imitation:
        from optim.imitation import ImitationConfig

        imitation = ImitationConfig(sheets=args.imitation, epochs=args.imitation_epochs)
    from optim.masks import MaskConfig

    masks = MaskConfig(epochs=args.mask_epochs)
    sheets = (plan["sheets"] + evaluations * per_eval + args.imitation) * args.seeds + extra
    n = spec.diameter_voxels
    devices = resolve_devices(device)
    seconds = gpu_seconds(sheets, n, len(devices)) if devices[0].startswith("cuda") else \
        cpu_seconds(sheets, n, usable_cores())
    rounded = "" if plan["sheets"] == args.budget else " (the budget rounded down to whole rollouts)"
    print(f"training on {plan['sheets']:,} sheets per seed{rounded}: {plan['rollouts']} rollouts of "
          f"{plan['episodes_per_rollout']} episode(s) in each of {plan['num_envs']} envs; about {sheets:,} "
          f"{n}-voxel sheets to simulate in all, typically {human_duration(seconds)} of simulation on "
          f"{'the GPU' if devices[0].startswith('cuda') else 'the CPU'}, plus the network's training")
    summary = train(args.out, args.target, budget=args.budget, seeds=args.seeds, fibers_per_face=k, config=config,
                    spec=spec, relax=RelaxConfig(), device=device, resume=args.resume, imitation=imitation,
                    masks=masks)
    print(f"best design seen in training: {summary['best_error']:.2%} after {summary['evaluations']} simulated sheets")
    import json

    for seed in range(args.seeds):
        card = json.loads((args.out / f"model_seed{seed}.card.json").read_text())
        result = card["evaluation"]["summary"]
        what = f"held-out error ({result['targets']} held-out targets)" if result["what"] == "held_out" else \
            "error on its target"
        print(f"seed {seed}: one-shot {what}: mean {result['mean_error']:.2%}, median {result['median_error']:.2%}")
    print(f"policies, model cards and TensorBoard logs in {args.out}/ (model_seed*.zip, model_seed*.card.json, tb/)")
    return 0


def cmd_masks(args) -> int:
    from optim.inverse import train_inverse
    from optim.masks import MAX_EPOCHS, MIN_EPOCHS, STEPS, MaskConfig

    spec, device = sheet_spec(args, 50), _device(args.device)
    k = fibers_per_face(args, spec.diameter_voxels)
    batch = args.batch if args.batch is not None else (32 if args.sheets < 10_000 else 128)
    config = MaskConfig(epochs=args.epochs, batch=batch, time_limit_s=args.time_limit)
    print(f"{args.sheets:,} random {k} + {k} designs on the {spec.diameter_voxels}-voxel sheet to simulate, "
          f"{sheets_estimate(args.sheets, spec.diameter_voxels, device)}, then "
          + (f"{args.epochs} epochs" if args.epochs is not None
             else f"the epochs for {STEPS:,} gradient steps ({MIN_EPOCHS} to {MAX_EPOCHS})")
          + " of the mask net")
    card = train_inverse(args.out, sheets=args.sheets, fibers_per_face=k, spec=spec, relax=relax_config(30_000),
                         config=config, seed=args.seed, device=device, resume=args.resume)
    print(f"{card['demonstrations']['kept']:,} demonstrations kept; {card['epochs']} epochs, validation loss "
          f"{card['validation_loss']:.4f}" + (" (stopped by --time-limit)" if card["time_limited"] else ""))
    print(f"mask net in {args.out}/{card['file']} (with {card['file'].replace('.pt', '.card.json')}, tb/); "
          f"use it with fibersheet evolve --masks {args.out}/{card['file']}")
    return 0


def cmd_design(args) -> int:
    import json

    if not Path(args.policy).exists():  # before torch's two seconds of import
        raise ValueError(f"{args.policy}: no such policy file")
    from optim.amortized import (
        design,
        held_out_report,
        mask_designs,
        nearest_designs,
        refine,
        refine_library,
        refine_population,
        start_shares,
    )
    from optim.policy import load_policy
    from sim.fibers import FiberPattern

    device = _device(args.device)
    if args.held_out:
        if args.out is None:
            raise ValueError("--held-out writes a folder of results: give it with --out DIR")
        held_out_report(args.policy, args.out, refine_sheets=args.refine or 0, batch=args.batch, seed=args.seed,
                        device=device, resume=args.resume)
        print((args.out / "held_out.md").read_text())
        print(f"results in {args.out}/ (held_out.json, held_out.md, held_out.png, targets/*.npy"
              + (", refine/*/)" if args.refine else ")"))
        return 0
    check_output_file(args.out)
    if args.batch != 1 and args.refine is not None:
        raise ValueError("--batch is for the one-shot design; --refine runs a search with its own generations")
    if args.run is not None and args.refine is None:
        raise ValueError("--run names the refinement's run folder: it goes with --refine SHEETS")
    if args.refine is not None:
        if args.run is None:
            raise ValueError("--refine runs a search with its own run folder: give it with --run DIR")
        model, meta = load_policy(args.policy)
        shares = start_shares(refine_population(args.refine), True, True)
        near = nearest_designs(args.policy, model, meta, [args.target], refine_library(refine_population(args.refine)),
                               device=device)
        decodes = mask_designs(args.policy, meta, [args.target], shares["masks"], args.seed)
        found = refine(args.run, args.target, model, meta, budget=args.refine, seed=args.seed, device=device,
                       resume=args.resume, policy_path=args.policy, nearest=None if near is None else near[0][0],
                       nearest_tops=None if near is None else near[0][2], masks=None if decodes is None else decodes[0])
        best = found["designs"][found["best_trial"]]
        result = {"error": found["best_error"], "design": {f: best[f] for f in ("top", "bottom")},
                  "sheet": found["sheet"], "policy_error": found["policy_error"]}
        if "error_eq1" in best:
            result["error_eq1"] = best["error_eq1"]
        print(f"the policy's design: {found['policy_error']:.2%}; after {found['evaluations']} sheets of refinement "
              f"(the policy's design among them): {found['best_error']:.2%}")
        print(f"the search's run folder: {args.run}/ (best.json, heights.png, fibers.png, error.png, policy.json)")
    else:
        result = design(args.policy, args.target, batch=args.batch, seed=args.seed, device=device)
        if args.batch > 1:
            print(f"the policy's own design: {result['policy_error']:.2%}; the best of one batch of "
                  f"{result['sheets']} sheets: the {result['source']} design")
        if "library_error" in result:
            print(f"the library's nearest design: {result['library_error']:.2%}; "
                  + ("it is better than the simulated ones, so it is the design given"
                     if result["source"] == "library" else "the simulated design is better"))
        print(f"design in {result['design_s'] * 1e3:.1f} ms, simulated error {result['error']:.2%}"
              + ("" if "error_eq1" not in result else
                 f" with the offset and tilt to the target removed (the literal Eq. 1: {result['error_eq1']:.2%})")
              + f" ({result['total_s']:.2f} s with the simulation)")
    n = result["sheet"]["diameter_voxels"]
    warn_fibers(FiberPattern.from_dict(result["design"], n), n, "the design")
    # The sheet goes with the fibers, so simulate, template and capture take the right one.
    keep = {k: result[k] for k in ("error", "error_eq1", "policy_error", "sheet") if k in result}
    # One key a line, each face's fibers on its line: readable on a terminal, and still JSON.
    text = "{\n" + ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in {**result["design"], **keep}.items()) \
        + "\n}"
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


def cmd_distill(args) -> int:
    from optim.distill import DistillConfig, distill

    families = tuple(f for f in args.families.split(",") if f)
    config = DistillConfig(targets=args.targets, budget=args.budget, families=families, keep=args.keep,
                           seed=args.seed)
    summary = distill(args.policy, config, device=_device(args.device), workers=args.workers, resume=args.resume)
    print(f"distilled {summary['distilled']} designs ({summary['sheets']} sheets; the searches' mean error "
          f"{summary['mean_error']:.2%}) into {args.policy.parent / summary['file']}: design and design --refine "
          "now look them up with the library")
    return 0


def cmd_compare(args) -> int:
    from optim.compare import compare
    from sim.spec import RelaxConfig

    budget = args.budget if args.budget is not None else (40 if args.quick else 2400)
    seeds = args.seeds if args.seeds is not None else (2 if args.quick else 3)
    population = 10 if args.quick else None
    ray_only = {"--cpus-per-cell": args.cpus_per_cell, "--gpus-per-cell": args.gpus_per_cell, "--retries": args.retries}
    if args.ray is None:
        given = [name for name, value in ray_only.items() if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)} apply to --ray only")
        ray, device = None, _device(args.device)
    else:
        from optim.cluster import RayOptions

        # The cells' GPUs are the cluster's, which this machine may not have: Ray checks them, not _device.
        ray = RayOptions(address=args.ray or None, cpus_per_cell=args.cpus_per_cell or 1,
                         gpus_per_cell=args.gpus_per_cell or 1, retries=2 if args.retries is None else args.retries)
        device = args.device
    try:
        result = compare(args.out, args.targets.split(","), args.methods.split(","), budget, seeds, population,
                         sheet_spec(args, 15 if args.quick else 50), RelaxConfig(), device, ray=ray,
                         masks=args.masks, decodes=args.decodes, decode_swaps=args.decode_swaps)
    except KeyboardInterrupt:
        print(f"interrupted: the finished cells and the others' checkpoints are kept in {args.out}/; rerun the "
              "same command to continue", file=sys.stderr)
        return 130
    print((args.out / "compare.md").read_text())
    targets = sorted({r["target"] for r in result.rows})
    cells = f"{args.out}/TARGET/METHOD/seedS/" if result.per_seed else f"{args.out}/TARGET/METHOD/"
    print(f"results in {args.out}/: compare.md, compare.json, {', '.join(t + '.png' for t in targets)} (best error "
          f"against simulated sheets), and a run folder per cell ({cells})")
    if result.failures:
        print(f"error: {len(result.failures)} cell(s) failed; the others finished. Rerun the same command to "
              "resume the failed ones:", file=sys.stderr)
        for f in result.failures:
            print(f"error:   {f['cell']}: {f['error']}", file=sys.stderr)
        return 1
    return 0 if result.rows else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fibersheet",
                                     description="Inverse design of fiber-constrained pneumatic sheets.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate", help="inflate one design or a batch of them and report the settled shapes")
    p.add_argument("design", type=Path, help="DESIGN.json: one pattern {top, bottom} or a list of them")
    p.add_argument("--device", default="cpu", help=DEVICE_HELP)
    p.add_argument("--out", type=Path, help="write heights and flags to this .npz")
    p.add_argument("--png", type=Path, help="write a picture of each sheet's heights with its fibers")
    add_sheet_options(p, 50)
    p.add_argument("--max-steps", type=int, default=30_000, help="step cap per sheet (default 30000)")
    p.set_defaults(func=cmd_simulate)

    e = sub.add_parser("evolve", help="evolve fiber designs for a target shape (the paper's GA, CMA-ES or AFPO)")
    e.add_argument("--method", default="memetic",
                   help="memetic (default: batched, structure-aware search), ga (the paper's), cmaes, afpo, "
                        "or ngopt (nevergrad, an optional extra)")
    e.add_argument("--objectives", help="afpo only: extra objectives, comma-separated: length,count,crossings")
    e.add_argument("--no-swaps", action="store_true",
                   help="memetic only: no fiber swaps ranked by the surrogate (swap 0, polish 0.5; the default "
                        "spends half of each generation on them)")
    e.add_argument("--shift", type=float,
                   help="memetic only: the share of the polish given first to moving a face's fibers together "
                        "(default 0; 0.5 helps on the 50-voxel sheet from about 1,000 sheets, and costs at "
                        "quick budgets)")
    e.add_argument("--masks", type=Path,
                   help="memetic only: a mask net (masks_seed0.pt from fibersheet masks or train --imitation, for "
                        "the same sheet and fibers a face) whose decodes of the target start every trial, and "
                        "lead its first restarts")
    e.add_argument("--decodes", type=int,
                   help="with --masks: the decodes in the first generation (default half of it, at most 24)")
    e.add_argument("--decode-swaps", type=int,
                   help="with --masks: catalog lines tried in each decoded fiber's place where the decodes are "
                        "fitted off the catalog's lattice, as on the paper's sheet (default 8; 0: none)")
    e.add_argument("--budget", type=int, help="simulated sheets per trial: stop before a generation would take "
                                             "a trial past this many (default: no limit)")
    e.add_argument("--target", default="saddle", help="saddle, monkey_saddle, or PATH.npy (n x n heights, metres)")
    e.add_argument("--fibers-per-face", type=int, help="fibers on each face (default 5; 7 for monkey_saddle)")
    e.add_argument("--population", type=int,
                   help="new sheets per generation (default 20, memetic/ngopt 48; --quick 10, memetic/ngopt 16; "
                        "with --budget B, memetic B / 30, 16 to 48, 8 under 240)")
    e.add_argument("--generations", type=int,
                   help="generations, the initial one included "
                        "(default 120, memetic/ngopt 50; --quick 10, memetic/ngopt 15; with --budget, as many as "
                        "it pays for)")
    e.add_argument("--trials", type=int, help="independent trials run side by side (default 3)")
    e.add_argument("--seed", type=int, default=0, help="seed of every trial's random stream (default 0)")
    add_sheet_options(e, "50, --quick 25")
    e.add_argument("--device", default="cpu", help=DEVICE_HELP)
    e.add_argument("--max-steps", type=int, default=30_000, help="simulator step cap per sheet")
    e.add_argument("--out", type=Path, required=True, help="run folder")
    e.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    e.add_argument("--quick", action="store_true",
                   help="small budget (25-voxel sheet, 1 trial; memetic and ngopt 16 x 15 = 240 sheets, the others "
                        "population 10, 10 generations): "
                        "about a minute on a CPU")
    e.set_defaults(func=cmd_evolve)

    r = sub.add_parser("report", help="the paper's Tables I-III for finished run folders")
    r.add_argument("runs", type=Path, nargs="+",
                   help="run folders written by evolve or train, or a compare folder (each of its runs)")
    r.add_argument("--out", type=Path, default=Path("report.md"), help="where to write the report (report.md)")
    r.set_defaults(func=cmd_report)

    c = sub.add_parser("capture", help="real marker heights from a RealSense D415 and the transfer error")
    c.add_argument("--baseline", type=Path, help="uninflated capture: a recording (.bag/.db3) or a .npz")
    c.add_argument("--inflated", type=Path, help="inflated capture: a recording (.bag/.db3) or a .npz")
    c.add_argument("--design", type=Path, required=True, help="the design's JSON (a pattern or a best.json)")
    c.add_argument("--trial", type=int, help="which design of a best.json (default: its best trial)")
    c.add_argument("--live", action="store_true", help="capture both from an attached camera instead")
    add_sheet_options(c, 50)
    c.add_argument("--device", default="cpu", help="where to simulate the design: " + DEVICE_HELP)
    c.add_argument("--out", type=Path, required=True,
                   help="folder for design.json, markers.json, transfer.json, markers.png and heights.png")
    c.set_defaults(func=cmd_capture)

    cb = sub.add_parser("calibrate", help="fit the sheet's numbers (growth, moduli) to captured sheets")
    cb.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE_DIR",
                    help="folders written by fibersheet capture (design.json and markers.json), fitted together")
    cb.add_argument("--fit", required=True,
                    help="comma-separated SheetSpec fields to fit, e.g. active_growth,fiber_modulus_pa")
    cb.add_argument("--holdout", type=Path, nargs="+", metavar="CAPTURE_DIR",
                    help="capture folders only scored, before and after, to check the fit")
    cb.add_argument("--bounds", help="NAME=LOW:HIGH,... in the field's units (default: a factor of 10 either way "
                                     "for moduli and density, 1.5 for the voxel size, half to twice the growth)")
    cb.add_argument("--spec", type=Path, help="the sheet to start from (default: the one the captures' designs "
                                              "were made for); fields it leaves out are theirs")
    cb.add_argument("--population", type=int, default=12, help="CMA-ES candidates a generation (default 12)")
    cb.add_argument("--generations", type=int, default=15, help="CMA-ES generations (default 15)")
    cb.add_argument("--seed", type=int, default=0, help="seed of the search and the bootstrap (default 0)")
    cb.add_argument("--device", default="cpu", help=DEVICE_HELP)
    cb.add_argument("--max-steps", type=int, default=30_000, help="simulator step cap per sheet")
    cb.add_argument("--out", type=Path, required=True,
                    help="run folder: spec.json (the calibrated sheet), calibration.json, plots, checkpoint")
    cb.add_argument("--resume", action="store_true", help="continue the calibration in --out from its checkpoint")
    cb.set_defaults(func=cmd_calibrate)

    t = sub.add_parser("template", help="a printable 1:1 SVG template of a design's fibers")
    t.add_argument("design", type=Path, help="DESIGN.json: a pattern, a list of them, or a run's best.json")
    t.add_argument("--out", type=Path, required=True, help="the .svg to write")
    t.add_argument("--index", "--trial", type=int, help="which design of the file (default: a best.json's best "
                                                        "trial, else the first)")
    t.add_argument("--pdf", action="store_true", help="also write a PDF beside it")
    add_sheet_options(t, 50)
    t.set_defaults(func=cmd_template)

    tr = sub.add_parser("train", help="train an RL policy (stable-baselines3) on FiberSheet-v0")
    tr.add_argument("--algo", default="ppo", help="ppo (default) or sac")
    tr.add_argument("--target", default="saddle",
                    help="saddle, monkey_saddle, PATH.npy, or distribution (rotated and scaled saddles and monkey "
                         "saddles, and shapes of random designs: a designer for targets it has not seen)")
    tr.add_argument("--budget", type=int, default=2400,
                    help="simulated sheets per seed (default 2400), rounded down to whole rollouts")
    tr.add_argument("--seeds", type=int, default=1, help="policies trained one after another, seeds 0..N-1 "
                                                          "(default 1), each on the whole --budget")
    tr.add_argument("--fibers-per-face", type=int, help="fibers on each face (default 5; 7 for monkey_saddle)")
    tr.add_argument("--policy-net", default="cnn",
                    help="cnn (default): a small CNN over the target and fiber grids; mlp: stable-baselines3's "
                         "flat MLP")
    tr.add_argument("--reward", default="final", help="final (default): minus the error once the design is "
                                                      "complete; delta: the drop in error at every fiber (every "
                                                      "step is simulated, so an episode costs 2k sheets)")
    tr.add_argument("--action", default="box", help="box (default): endpoints in [-1, 1]; discrete: grid indices")
    tr.add_argument("--envs", type=int, default=8,
                    help="episodes run side by side, their sheets simulated as one batch (default 8; a GPU "
                         "takes hundreds)")
    tr.add_argument("--episodes-per-rollout", type=int, default=2,
                    help="episodes each env plays between two updates of the policy (default 2)")
    tr.add_argument("--pool-size", type=int, default=64,
                    help="random designs simulated for the distribution's design family (default 64)")
    tr.add_argument("--imitation", type=int, default=0,
                    help="first imitate this many simulated random designs (each one's shape is a target it meets "
                         "exactly), then reinforcement learning; their sheets come on top of --budget (default 0)")
    tr.add_argument("--imitation-epochs", type=int, default=20, help="passes over the demonstrations (default 20)")
    tr.add_argument("--mask-epochs", type=int,
                    help="with --imitation: passes of the mask net over the same demonstrations (default enough "
                         "for 10,000 gradient steps, 30 to 300; 0: no mask net); it predicts which voxels carry "
                         "fibers, and design --refine starts from its decodes too")
    tr.add_argument("--checkpoint-every", type=int, default=512,
                    help="sheets between checkpoints, rounded up to whole rollouts (default 512)")
    tr.add_argument("--eval-every", type=int, default=0,
                    help="sheets between one-shot evaluations on the held-out set, logged to TensorBoard "
                         "(default 0: at the end only)")
    tr.add_argument("--held-out-per-family", type=int, default=2,
                    help="held-out targets per family for the model card (6 families; default 2)")
    add_sheet_options(tr, 50)
    tr.add_argument("--device", default="cpu", help="the simulator's device: " + DEVICE_HELP)
    tr.add_argument("--policy-device", default="auto",
                    help="where the network trains: auto (default: the GPU when the simulator uses one), cpu, cuda")
    tr.add_argument("--out", type=Path, required=True,
                    help="folder for the policies (model_seed*.zip), their model cards, best.json, history.json and "
                         "tb/")
    tr.add_argument("--resume", action="store_true",
                    help="continue the training in --out from its checkpoint (a larger --budget trains on)")
    tr.set_defaults(func=cmd_train)

    d = sub.add_parser("design", help="design fibers for a target with a trained policy, in one pass or as the "
                                      "start of a short search")
    d.add_argument("--policy", type=Path, required=True, help="a model_seed*.zip written by train")
    which = d.add_mutually_exclusive_group(required=True)
    which.add_argument("--target", help="saddle, monkey_saddle or PATH.npy")
    which.add_argument("--held-out", action="store_true",
                       help="score the policy on its fixed held-out set (the model card's), written to --out DIR")
    d.add_argument("--refine", type=int, metavar="SHEETS",
                   help="refine the policy's design with the default optimizer (memetic) for this many sheets, "
                        "the policy's design among them")
    d.add_argument("--batch", type=int, default=1, metavar="SHEETS",
                   help="simulate this many candidates together and give the best (the policy's "
                        "design and samples of it, the target's textbook layouts, the mask net's decodes, the "
                        "library's nearest designs with their faces crossed); on a "
                        "CUDA machine 64 cost about what one does (default 1: the policy's design); with --held-out a "
                        "column of its own, and not with --target and --refine")
    d.add_argument("--run", type=Path, help="with --refine and --target: the search's run folder")
    d.add_argument("--seed", type=int, default=0, help="seed of the refinement and of the policy's samples (0)")
    d.add_argument("--resume", action="store_true", help="continue an interrupted refinement")
    d.add_argument("--device", default="cpu", help="where to simulate the design: " + DEVICE_HELP)
    d.add_argument("--out", type=Path, help="write the design JSON here (with --held-out: a folder for the results)")
    d.set_defaults(func=cmd_design)

    mk = sub.add_parser("masks", help="train a mask net on simulated random designs, to start evolve's search "
                                      "(evolve --masks)")
    mk.add_argument("--sheets", type=int, default=30_000,
                    help="random designs to simulate as demonstrations (default 30,000: a few minutes on a GPU; "
                         "on a CPU a few thousand)")
    mk.add_argument("--fibers-per-face", type=int, help="fibers on each face of the random designs (default 5)")
    mk.add_argument("--epochs", type=int,
                    help="passes over the demonstrations (default enough for 10,000 gradient steps, 30 to 300: "
                         "about 190 for 2,000 sheets, 139 for 10,000 and 45 for 30,000 at --batch 128)")
    mk.add_argument("--batch", type=int,
                    help="demonstrations per gradient step (default 32 under 10,000 sheets, 128 from there)")
    mk.add_argument("--time-limit", type=float, help="seconds of training after which no epoch starts (default none)")
    mk.add_argument("--seed", type=int, default=0, help="seed of the designs' draw and of the training (default 0)")
    add_sheet_options(mk, 50)
    mk.add_argument("--device", default="cpu", help=DEVICE_HELP)
    mk.add_argument("--out", type=Path, required=True, help="folder for the net, its card and its demonstrations")
    mk.add_argument("--resume", action="store_true", help="continue an interrupted training in --out")
    mk.set_defaults(func=cmd_masks, target=None)

    ds = sub.add_parser("distill", help="run the default optimizer on training targets of a policy and add its "
                                        "best designs to the policy's library, for design and design --refine")
    ds.add_argument("--policy", type=Path, required=True, help="a model_seed*.zip written by train --target "
                                                               "distribution")
    ds.add_argument("--targets", type=int, default=96,
                    help="targets drawn from the policy's training distribution, each searched (default 96)")
    ds.add_argument("--budget", type=int, default=480, help="simulated sheets per target's search (default 480)")
    ds.add_argument("--families", default="saddle,monkey_saddle",
                    help="the distribution's families the targets come from, in turn (default saddle,monkey_saddle; "
                         "the library's random designs already meet the design family's shapes exactly)")
    ds.add_argument("--keep", type=int, default=1,
                    help="designs kept per target's search: its best, then its final pool's by rank (default 1)")
    ds.add_argument("--seed", type=int, default=0, help="seed of the targets' draw and the searches (default 0)")
    ds.add_argument("--workers", type=int, default=0,
                    help="processes for the searches' host work beside the simulator (default 0: none; -1: the "
                         "cores less two; the results do not depend on it)")
    ds.add_argument("--device", default="cpu", help="the simulator's device: " + DEVICE_HELP)
    ds.add_argument("--resume", action="store_true", help="continue an interrupted distillation from its checkpoint")
    ds.set_defaults(func=cmd_distill)

    cp = sub.add_parser("compare", help="compare optimizers on equal budgets of simulated sheets")
    cp.add_argument("--targets", default="saddle,monkey_saddle",
                    help="comma-separated: saddle, monkey_saddle, PATH.npy (default saddle,monkey_saddle)")
    cp.add_argument("--methods", default="memetic,ga,cmaes,afpo,ppo",
                    help="comma-separated optimizers, each run on every target: memetic, ga, cmaes, afpo, ppo, "
                         "ngopt, memetic-masks (with --masks) (default %(default)s)")
    cp.add_argument("--budget", type=int, help="simulated sheets per seed (default 2400, --quick 40)")
    cp.add_argument("--masks", type=Path,
                    help="the mask net (masks_seed0.pt from fibersheet masks) whose decodes start method "
                         "memetic-masks, the memetic search from a learned start")
    cp.add_argument("--decodes", type=int,
                    help="with --masks: memetic-masks' decodes in its first generation (default half of it, at "
                         "most 24)")
    cp.add_argument("--decode-swaps", type=int,
                    help="with --masks: catalog lines tried in each decoded fiber's place where the decodes are "
                         "fitted off the catalog's lattice, as on the paper's sheet (default 8; 0: none)")
    cp.add_argument("--seeds", type=int, help="seeds per method (default 3, --quick 2)")
    add_sheet_options(cp, "50, --quick 15")
    cp.add_argument("--device", default="cpu", help=DEVICE_HELP)
    cp.add_argument("--quick", action="store_true", help="a few minutes on a CPU: 15-voxel sheet, budget 40")
    cp.add_argument("--out", type=Path, required=True,
                    help="a folder for compare.md/.json, a plot per target and a run folder per cell; rerunning "
                         "the same command skips the cells that finished and resumes the others")
    cp.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                    help="run each (target, method, seed) as a Ray task: on a Ray of this machine's cores and "
                         "GPUs, or on the cluster at ADDRESS (auto, HOST:6379, ray://HOST:10001), where --out "
                         'must be storage every node shares. Needs pip install -e ".[cluster]"')
    cp.add_argument("--cpus-per-cell", type=float,
                    help="with --ray: CPU cores each cell asks for, and its simulator's threads (default 1)")
    cp.add_argument("--gpus-per-cell", type=float,
                    help="with --ray and --device cuda: GPUs each cell asks for; 0.5 runs two cells on a GPU "
                         "(default 1)")
    cp.add_argument("--retries", type=int,
                    help="with --ray: how often a cell whose worker or node died runs again, resuming from its "
                         "checkpoint (default 2)")
    cp.set_defaults(func=cmd_compare)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from sim.simulate import SimulationDiverged  # after the parse: --help needs no Warp

    try:
        return args.func(args)
    except ValueError as exc:  # every bad setting or input (DesignError, TargetError, RunError, ...): no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `fibersheet report RUN | head` closed the pipe early: not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # a path that cannot be read or written: a missing folder, a file where one is wanted
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except SimulationDiverged as exc:  # a sheet the command needs settled (a named target's hand design)
        print(f"error: {exc}; the sheet's settings (--spec) or --max-steps do not let it settle", file=sys.stderr)
        return 2
