"""Does the training pipeline learn when sheets cost nothing? PPO with the CNN on a stand-in for the simulator.

The stand-in's top heights are a Gaussian blur (sigma 2 voxels) of the top fiber mask less the bottom one,
times 10 mm: fibers still decide the shape, but a sheet costs microseconds. The target is the stand-in shape of
the hand saddle's design. Everything else (env, vector env, SB3 adapter, GridCNN, rollouts, scoring with offset
and tilt removed, the model card's one-shot evaluation) is the real pipeline, so a flat curve here would be a
bug in it, not a lack of sheets. Writes OUT/standin.json and prints the episode error every few rollouts.

    python bench/rl_standin.py --out DIR [--episodes 6400] [--action box|discrete] [--diameter 15]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs.fiber_sheet  # noqa: E402
import envs.vector  # noqa: E402
import optim.amortized  # noqa: E402
from optim.rl import RLConfig, train  # noqa: E402
from sim import SheetSpec  # noqa: E402
from sim.fibers import hand_saddle  # noqa: E402
from sim.grid import disc_mask  # noqa: E402
from sim.simulate import SimResult  # noqa: E402


def stand_in(designs, spec=None, config=None, device=None) -> SimResult:
    n = spec.diameter_voxels
    heights = np.zeros((len(designs), 3, n, n))
    for k, d in enumerate(designs):
        heights[k, 2] = 0.01 * gaussian_filter(d.mask("top", n).astype(float) - d.mask("bottom", n).astype(float), 2)
    heights[:, :, ~disc_mask(n)] = np.nan
    ones = np.ones(len(designs), bool)
    return SimResult(heights, None, None, ones, ~ones, ones.astype(int), np.zeros(len(designs)), list(designs))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=6400)
    ap.add_argument("--action", default="box")
    ap.add_argument("--diameter", type=int, default=15)
    args = ap.parse_args()
    for module in (envs.vector, envs.fiber_sheet, optim.amortized):
        module.simulate = stand_in
    spec = SheetSpec(diameter_voxels=args.diameter)
    args.out.mkdir(parents=True, exist_ok=True)
    target = args.out / "target.npy"
    np.save(target, stand_in([hand_saddle(args.diameter)], spec).top[0])
    config = RLConfig(action=args.action, num_envs=64, episodes_per_rollout=1, checkpoint_every=10 ** 9)
    t0 = time.perf_counter()
    train(args.out / "run", str(target), budget=args.episodes, spec=spec, config=config, progress=False)
    history = json.loads((args.out / "run" / "history.json").read_text())
    card = json.loads((args.out / "run" / "model_seed0.card.json").read_text())
    errors = [r["mean_error"] for r in history]
    summary = {"episodes": args.episodes, "action": args.action, "diameter": args.diameter,
               "wall_s": time.perf_counter() - t0, "first_rollouts": float(np.mean(errors[:5])),
               "last_rollouts": float(np.mean(errors[-5:])), "one_shot": card["evaluation"]["summary"]["mean_error"],
               "episode_error_per_rollout": errors}
    (args.out / "standin.json").write_text(json.dumps(summary, indent=1))
    print("episode error every 5th rollout: " + " ".join(f"{e:.0%}" for e in errors[::5]))
    print(f"first 5 rollouts {summary['first_rollouts']:.0%}, last 5 {summary['last_rollouts']:.0%}, one-shot "
          f"{summary['one_shot']:.0%}, {summary['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
