"""How good the designs are that lead a search's restarts, against those of its first generation.

``MaskStarts.designs`` draws a target's decodes in one seeded draw: the first ``--decodes`` for the first
generation and as many more for each of the first restarts. This simulates the first generation's and the
first two restarts' designs of each reachable target (the settled shape of a random 5 + 5 design of the
uniform draw, ``--seed``) and writes OUT/restart_leads.json: each design's error (the literal Eq. 1), per
target and group. A restart that starts far behind the first start has fewer sheets left to catch up.

    python bench/restart_leads.py --masks /tmp/mk50/masks_seed0.pt --out OUT/leads --targets 8 --seed 31337
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from decode_fit import decode_args  # noqa: E402
from memetic_study import reachable_designs  # noqa: E402

from optim.evaluate import genome_to_pattern  # noqa: E402
from optim.inverse import MaskStarts  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402
from sim.metrics import simulation_error  # noqa: E402

GROUPS = 3  # the first generation and the first two restarts


def main():
    args = decode_args(__doc__, 31337)
    starts = MaskStarts(args.masks, args.decodes, 0)
    n, k = starts.designer.n, starts.designer.k
    spec = SheetSpec(diameter_voxels=n)
    _, tops = reachable_designs(args.targets, args.seed, k, spec, args.device)
    groups = []
    for top in tops:
        first, later = starts.designs(top)
        groups.append([first] + (list(later[:GROUPS - 1]) if later is not None else []))
    every = np.concatenate([g for target in groups for g in target])
    t0 = time.perf_counter()
    result = simulate([genome_to_pattern(g) for g in every], spec=spec, device=args.device)
    sim_s = time.perf_counter() - t0
    errors, i = [], 0
    for t, target in enumerate(groups):
        errors.append([])
        for g in target:
            errors[-1].append([simulation_error(result.top[i + j], tops[t]) for j in range(len(g))])
            i += len(g)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "restart_leads.json").write_text(json.dumps({
        "masks": str(args.masks), "n": n, "k": k, "seed": args.seed, "decodes": args.decodes,
        "device": args.device, "sim_s": sim_s, "errors": errors}, indent=1))
    print(f"{'target':<8} " + " ".join(f"{name:>22}" for name in ("first generation", "restart 1", "restart 2")))
    for t, target in enumerate(errors):
        print(f"{t:<8} " + " ".join(f"{min(e):>10.2%} (median {np.median(e):6.2%})" for e in target))
    for g, name in enumerate(("first generation", "restart 1", "restart 2")):
        best = [min(target[g]) for target in errors if len(target) > g]
        print(f"{name}: best of {args.decodes} {np.mean(best):.2%} over {len(best)} targets")
    print(f"simulating {len(every)} sheets: {sim_s:.0f} s")


if __name__ == "__main__":
    main()
