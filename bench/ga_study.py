"""The paper's three-trial saddle study (p = 20, g = 120) with chosen relaxation settings; wall time as JSON.

    python bench/ga_study.py --device cuda --out /tmp/study --relax '{"settle_steps": 3}'

The same run as ``fibersheet evolve --trials 3`` (the run folder is written under --out); this script only
adds RelaxConfig overrides, so settle settings can be compared end to end on one machine.
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from optim.methods import make_method  # noqa: E402
from optim.run import evolve  # noqa: E402
from sim import RelaxConfig, SheetSpec  # noqa: E402


def study(folder: Path, device: str, relax: dict | None = None, generations: int = 120) -> dict:
    """The study run in ``folder`` (a new folder); its wall time, errors, evaluations and the simulator's share."""
    relax = relax or {}
    t0 = time.perf_counter()
    method = make_method("ga", fibers_per_face=5, population=20, generations=generations, trials=3, seed=0)
    summary = evolve(folder, "saddle", method, SheetSpec(), RelaxConfig(**relax), device, progress=False)
    wall = time.perf_counter() - t0
    timing = json.loads((folder / "timing.json").read_text())
    return {"device": device, "relax": relax, "generations": generations, "wall_s": wall,
            "best_error": summary["best_error"], "errors": [d["error"] for d in summary["designs"]],
            "evaluations": summary["evaluations"], "sim_s": sum(r["sim_s"] for r in timing),
            "generations_s": sum(r["wall_s"] for r in timing),
            "steps_max_median": sorted(r["steps_max"] for r in timing)[len(timing) // 2]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--relax", type=json.loads, default={})
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    row = study(args.out / "run", args.device, args.relax)
    (args.out / "study.json").write_text(json.dumps(row, indent=1))
    print(json.dumps(row))


if __name__ == "__main__":
    main()
