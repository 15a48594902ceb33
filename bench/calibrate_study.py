"""Calibration study: how well ``fibersheet calibrate`` recovers a known sheet from synthetic captures.

The true sheet grows 0.24 where the designs assume the default 0.30, and its fibers are half as stiff
(4.5 MPa). Captures: ``hardware.synthetic.calibration_designs`` simulated on it, each marker with Gaussian
noise of ``--noise-mm`` and the sheet resting with a random 1° tilt; three designs are fitted, the
asymmetric one held out. For every noise level and seed: the fitted growth and fiber modulus with their
1-sigma uncertainty, the transfer errors before and after on the fitted and the held-out captures, and the
noise floor (the errors of the true sheet itself). Then one run that fits the three moduli and the growth
together, to show what calibrate reports as not identifiable.

Writes OUT/study.json (and each run folder under OUT/runs/) and prints a table last.

    python bench/calibrate_study.py --out bench/results/calibrate
    python bench/calibrate_study.py --out bench/results/calibrate --quick      # one seed at 0.1 mm
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_sim import device_name, save_json  # noqa: E402
from hardware import identify  # noqa: E402
from hardware.calibrate import CalibrationConfig, calibrate  # noqa: E402
from hardware.captured import write_design, write_marker_heights  # noqa: E402
from hardware.synthetic import calibration_designs, measured_markers  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.grid import marker_centres_m  # noqa: E402
from sim.metrics import marker_heights  # noqa: E402

FITTED, HELD_OUT = ("saddle", "stripes", "crossed"), ("asymmetric",)
TRUTH = {"active_growth": 0.24, "fiber_modulus_pa": 4.5e6}


def make_captures(folder: Path, designs, true_heights, made: SheetSpec, noise_m: float, seed: int):
    """One capture folder per design; returns them and the measured heights (for the noise floor)."""
    rng = np.random.default_rng(seed)
    folders, measured = {}, {}
    for name, design in designs.items():
        f = folder / name
        f.mkdir(parents=True)
        write_design(f, design, made)
        measured[name] = measured_markers(true_heights[name], made.diameter_voxels, made.voxel_size_m,
                                          noise_m=noise_m, rng=rng)
        write_marker_heights(f, measured[name], synthetic={"noise_m": noise_m, "seed": seed})
        folders[name] = f
    return folders, measured


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise-mm", default="0.1,0.2,0.3")
    ap.add_argument("--population", type=int, default=6)
    ap.add_argument("--generations", type=int, default=3)
    ap.add_argument("--moduli-population", type=int, default=12, help="CMA-ES budget of the moduli run "
                                                                     "(default: calibrate's own, 12 x 15)")
    ap.add_argument("--moduli-generations", type=int, default=15)
    ap.add_argument("--parts", default="noise,moduli", help="which parts to run; study.json keeps the others'")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--quick", action="store_true", help="one seed at 0.1 mm, no moduli run")
    args = ap.parse_args()
    parts = {"noise"} if args.quick else set(args.parts.split(","))
    noises = [0.1] if args.quick else [float(v) for v in args.noise_mm.split(",")] if "noise" in parts else []
    seeds = 1 if args.quick else args.seeds
    made = SheetSpec(diameter_voxels=args.diameter)
    true = replace(made, **TRUTH)
    designs = calibration_designs(args.diameter)
    started = time.perf_counter()
    truth_sim = simulate(list(designs.values()), spec=true, device=args.device)
    true_heights = {name: marker_heights(truth_sim.top[k]) for k, name in enumerate(designs)}
    xy = marker_centres_m(args.diameter, made.voxel_size_m)
    config = CalibrationConfig(population=args.population, generations=args.generations)
    out_json = args.out / "study.json"
    report = json.loads(out_json.read_text()) if out_json.exists() else {}
    report.update({"device": device_name(args.device), "diameter_voxels": args.diameter, "truth": TRUTH,
                   "start": {k: getattr(made, k) for k in TRUTH}})
    if "noise" in parts:
        report.update(search=config.to_dict(), runs=[])
    for noise_mm in noises:
        for seed in range(seeds):
            tag = f"noise{noise_mm:g}mm_seed{seed}"
            folders, measured = make_captures(args.out / "captures" / tag, designs, true_heights, made,
                                              noise_mm * 1e-3, seed)
            t0 = time.perf_counter()
            summary = calibrate(args.out / "runs" / tag, [folders[n] for n in FITTED],
                                [folders[n] for n in HELD_OUT], fit=tuple(TRUTH), config=config,
                                device=args.device, progress=False)
            floor = {group: float(identify.transfer_errors(np.stack([true_heights[n] for n in names]),
                                                           np.stack([measured[n] for n in names]), xy).mean())
                     for group, names in (("fitted", FITTED), ("held_out", HELD_OUT))}
            report["runs"].append({
                "noise_mm": noise_mm, "seed": seed, "wall_s": time.perf_counter() - t0,
                "sheets": summary["sheets_simulated"], "floor": floor, "transfer_error": summary["transfer_error"],
                "fitted": {k: {f: summary["fitted"][k].get(f) for f in ("value", "uncertainty", "identifiable")}
                           for k in TRUTH}})
            save_json(out_json, report)
    if "moduli" in parts:
        folders, _ = make_captures(args.out / "captures" / "moduli", designs, true_heights, made, 1e-4, 0)
        fit = ("active_growth", "passive_modulus_pa", "active_modulus_pa", "fiber_modulus_pa")
        moduli_config = CalibrationConfig(population=args.moduli_population, generations=args.moduli_generations)
        summary = calibrate(args.out / "runs" / "moduli", [folders[n] for n in FITTED],
                            [folders[n] for n in HELD_OUT], fit=fit, config=moduli_config, device=args.device,
                            progress=False)
        true_ratio = {"active_modulus_pa / passive_modulus_pa": true.active_modulus_pa / true.passive_modulus_pa,
                      "fiber_modulus_pa / passive_modulus_pa": true.fiber_modulus_pa / true.passive_modulus_pa}
        report["moduli"] = {"fit": fit, "noise_mm": 0.1, "search": moduli_config.to_dict(),
                            "fitted": summary["fitted"],
                            "not_identifiable": summary["not_identifiable"],
                            "determined_combinations": [{**c, "truth": true_ratio.get(c["combination"])}
                                                        for c in summary["determined_combinations"]],
                            "null_checks": summary["null_checks"], "transfer_error": summary["transfer_error"],
                            "sheets": summary["sheets_simulated"]}
    report["wall_s"] = time.perf_counter() - started
    save_json(out_json, report)

    search = report.get("search", config.to_dict())
    print(f"device: {report['device']}; {args.diameter}-voxel sheet; truth growth 0.24, fibers 4.5 MPa "
          f"(start 0.30, 9 MPa); CMA-ES {search['population']} x {search['generations']}")
    print("| noise (mm) | seed | growth ± 1σ | fiber (MPa) ± 1σ | fitted: before → after (floor) | "
          "held out: before → after (floor) | sheets |")
    print("|---|---|---|---|---|---|---|")
    for r in report.get("runs", []):
        g, f, e = r["fitted"]["active_growth"], r["fitted"]["fiber_modulus_pa"], r["transfer_error"]
        print(f"| {r['noise_mm']:g} | {r['seed']} | {g['value']:.4f} ± {g['uncertainty']:.4f} | "
              f"{f['value'] / 1e6:.2f} ± {f['uncertainty'] / 1e6:.2f} | {e['fitted']['before']:.2%} → "
              f"{e['fitted']['after']:.2%} ({r['floor']['fitted']:.2%}) | {e['held_out']['before']:.2%} → "
              f"{e['held_out']['after']:.2%} ({r['floor']['held_out']:.2%}) | {r['sheets']} |")
    if "moduli" in report:
        m = report["moduli"]
        g, e = m["fitted"]["active_growth"], m["transfer_error"]
        growth = f"{g['value']:.4f} ± {g['uncertainty']:.4f}" if g["identifiable"] else "not identifiable"
        print(f"moduli + growth fitted together (CMA-ES {m['search']['population']} x {m['search']['generations']}, "
              f"{m['sheets']} sheets): not identifiable: {', '.join(u['parameter'] for u in m['not_identifiable'])}; "
              f"growth {growth}; transfer error fitted {e['fitted']['before']:.2%} → {e['fitted']['after']:.2%}, "
              f"held out {e['held_out']['before']:.2%} → {e['held_out']['after']:.2%}")
        for c in m["determined_combinations"]:
            print(f"  {c['combination']} = {c['value']:.4g} ± {c['uncertainty']:.2g} (truth {c['truth']:.4g})")
    print(f"wrote {out_json} ({report['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
