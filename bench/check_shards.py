"""One batch whole and cut into shards on the same device(s): the results must be bitwise the same.

    python bench/check_shards.py --device cuda --batch 64 --shards 1,2,4
    python bench/check_shards.py --device cuda:all --batch 512      # one shard per visible GPU
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_sim import random_designs, save_json  # noqa: E402
from sim import SheetSpec, simulate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--diameter", type=int, default=50)
    ap.add_argument("--shards", default="1,2,4")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    spec = SheetSpec(diameter_voxels=args.diameter)
    designs = random_designs(args.batch, args.diameter, seed=2)
    simulate(designs[:1], spec=spec, device=args.device)  # compile
    rows, first = [], None
    for shards in [int(s) for s in args.shards.split(",")]:
        t0 = time.perf_counter()
        result = simulate(designs, spec=spec, device=args.device, shards=shards)
        wall = time.perf_counter() - t0
        if first is None:
            first = result
        same = bool(np.array_equal(result.positions, first.positions, equal_nan=True)
                    and np.array_equal(result.steps, first.steps))
        rows.append({"device": args.device, "batch": args.batch, "shards": shards, "wall_s": wall,
                     "bitwise_equal_to_first": same})
        print(json.dumps(rows[-1]), flush=True)
    save_json(args.out, rows)
    if not all(r["bitwise_equal_to_first"] for r in rows):
        raise SystemExit("sharded results differ")


if __name__ == "__main__":
    main()
