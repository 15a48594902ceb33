"""Env steps per second: the single FiberSheet env against the native vector env (one simulation per step).

    python bench/bench_env.py --diameter 25 --envs 1,64 --episodes 2 --out bench/results/env.json
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs import FiberSheetEnv, FiberSheetVectorEnv  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--diameter", type=int, default=25)
    ap.add_argument("--envs", default="1,64")
    ap.add_argument("--episodes", type=int, default=2, help="episodes per env")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    rows = []
    rng = np.random.default_rng(0)
    for n_envs in [int(v) for v in args.envs.split(",")]:
        steps = 10 * args.episodes
        if n_envs == 1:
            env = FiberSheetEnv(diameter=args.diameter, device=args.device)
            env.reset(seed=0)
            t0 = time.perf_counter()
            for _ in range(steps):
                _, _, term, _, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
                if term:
                    env.reset()
            wall = time.perf_counter() - t0
            kind = "single env"
        else:
            env = FiberSheetVectorEnv(num_envs=n_envs, diameter=args.diameter, device=args.device)
            env.reset(seed=0)
            t0 = time.perf_counter()
            for _ in range(steps):
                env.step(rng.uniform(-1, 1, (n_envs, 4)).astype(np.float32))
            wall = time.perf_counter() - t0
            kind = "vector env"
        row = {"kind": kind, "num_envs": n_envs, "diameter": args.diameter, "device": args.device,
               "env_steps": steps * n_envs, "wall_s": wall, "env_steps_per_s": steps * n_envs / wall,
               "sheets_per_s": args.episodes * n_envs / wall}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
