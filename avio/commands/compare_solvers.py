"""Compare the GTSAM sliding window with the torch Gauss-Newton replica on the same windows.

    avio-compare [--data DIR | --window FILE...] [--windows N]
        [--dtype float64|float32] [--mode learned|random_walk|visual] [--preset cpu|full]
        [--no-bias-chain] [--marginalized] [--json PATH]

With --data DIR (an ASL sequence with ground truth) windows follow that sequence: its true
keyframe states, raw IMU, calibration and IMU noise, with a random scene of points seen from the
true cameras (EuRoC has no depth), a perturbed start and noisy edges with outliers. Without
--data or --window, that sequence is the built-in default one (rendered once, then reused).
--synthetic uses free-standing synthetic windows instead (random scene, smooth trajectory,
synthesized IMU).
--marginalized first solves a window one keyframe longer and marginalises its oldest keyframe,
so that the compared window carries a marginalisation prior.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tqdm import tqdm

from avio.backend.gtsam_window import solve_window
from avio.backend.marginalization import marginalize_oldest
from avio.backend.problem import MODES, SolveConfig
from avio.backend.window import load_window
from avio.cli import add_device_arg, run_main
from avio.data.default_sequence import ensure_default_sequence
from avio.devices import resolve_device
from avio.errors import SolverError
from avio.eval.solver_compare import compare_window, summarize
from avio.eval.synthetic_windows import (
    PRESETS,
    WindowPreset,
    make_synthetic_window,
    windows_from_sequence,
)
from avio.io_utils import atomic_write_text


def _windows(args: argparse.Namespace, config: SolveConfig):
    if args.window:
        for path in args.window:
            yield load_window(path)
        return
    p = PRESETS[args.preset]
    if not args.synthetic and args.data is None:
        args.data = ensure_default_sequence()[0]
    if args.data:
        if args.marginalized:
            longer = WindowPreset(p.n_frames + 1, p.patches_per_frame, p.n_targets)
            for w in windows_from_sequence(args.data, args.windows, longer):
                yield marginalize_oldest(solve_window(w, config).window, config)
        else:
            yield from windows_from_sequence(args.data, args.windows, p)
        return
    for seed in range(args.windows):
        if args.marginalized:
            longer = WindowPreset(p.n_frames + 1, p.patches_per_frame, p.n_targets)
            w = make_synthetic_window(seed, longer)
            yield marginalize_oldest(solve_window(w, config).window, config)
        else:
            yield make_synthetic_window(seed, p)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, help="ASL sequence folder with ground truth")
    src.add_argument("--window", type=Path, nargs="+", help="recorded window .npz files")
    src.add_argument("--synthetic", action="store_true",
                     help="free-standing synthetic windows instead of a sequence")
    ap.add_argument("--windows", type=int, default=20)
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--mode", choices=MODES, default="learned")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    ap.add_argument("--no-bias-chain", action="store_true",
                    help="learned mode: the paper's model, without the between-bias factors "
                         "that tracking adds by default (VioConfig.bias_chain)")
    ap.add_argument("--marginalized", action="store_true")
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--damping", type=float, default=1e-4)
    ap.add_argument("--n-fixed", type=int, default=2,
                    help="visual mode: leading keyframes held fixed (gauge and scale)")
    add_device_arg(ap, "the torch replica")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the full summary here")
    args = ap.parse_args(argv)
    resolve_device(args.device)
    torch.set_num_threads(1)
    config = SolveConfig(mode=args.mode, iters=args.iters, damping=args.damping,
                         n_fixed=args.n_fixed,
                         bias_chain=args.mode == "learned" and not args.no_bias_chain)
    dtype = getattr(torch, args.dtype)
    n = len(args.window) if args.window else args.windows
    results, failed = [], []
    for i, w in enumerate(tqdm(_windows(args, config), total=n, file=sys.stderr)):
        try:
            results.append(compare_window(w, config, dtype, args.device))
        except SolverError as exc:  # reported, not hidden: counted in the summary
            failed.append(i)
            print(f"window {i}: {exc}", file=sys.stderr)
    if not results:
        raise SolverError(f"GTSAM could not solve any of the {n} windows")
    summary = summarize(results)
    summary["gtsam_failed_windows"] = failed
    summary.update(mode=args.mode, dtype=args.dtype, preset=args.preset,
                   marginalized=bool(args.marginalized), bias_chain=config.bias_chain)
    if args.json:
        atomic_write_text(args.json, json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if not k.endswith("cost")}, indent=2))
    return 0


def cli() -> None:
    """Console entry point ``avio-compare``."""
    sys.exit(run_main(main))
