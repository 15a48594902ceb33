"""The ``fibersheet`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _device(name: str) -> str:
    import warp as wp

    if name.startswith("cuda") and not wp.is_cuda_available():
        raise SystemExit(f"error: --device {name}: no CUDA device is available here; use --device cpu")
    return name


def cmd_simulate(args) -> int:
    from tqdm import tqdm

    from .fibers import DesignError, load_designs
    from .plot import save_heights
    from .simulate import simulate
    from .spec import RelaxConfig, SheetSpec

    spec = SheetSpec(diameter_voxels=args.diameter)
    try:
        designs = load_designs(args.design, spec.diameter_voxels)
    except DesignError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config = RelaxConfig(max_steps=args.max_steps)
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fibersheet", description="Inverse design of fiber-constrained pneumatic sheets.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate", help="inflate one design or a batch of them and report the settled shapes")
    p.add_argument("design", type=Path, help="DESIGN.json: one pattern {top, bottom} or a list of them")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--out", type=Path, help="write heights and flags to this .npz")
    p.add_argument("--png", type=Path, help="write a picture of each sheet's heights with its fibers")
    p.add_argument("--diameter", type=int, default=50, help="voxels across the disc (default 50)")
    p.add_argument("--max-steps", type=int, default=30_000, help="step cap per sheet (default 30000)")
    p.set_defaults(func=cmd_simulate)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # bad settings or inputs: a clear message, not a traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
