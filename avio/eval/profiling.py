"""Timings of one tracking step of both back ends, split where the time goes.

    python -m avio.eval.profiling [--preset cpu full] [--mode learned] [--repeats 7]

Per preset (synthetic window of ``synthetic_windows.PRESETS``): the GTSAM step (build +
``config.iters`` GN iterations, fast path and, with ``--reference``, the all-CustomFactor
path) and its parts, the torch preintegration and the torch GN forward and backward (a scalar
of the solution w.r.t. targets, weights and predicted biases, as ``avio.eval.solver_compare``).
Each number is the minimum over the repeats of both wall time and process CPU time (ms):
on a shared machine CPU time is the steadier one; both are reported.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from avio.backend import gtsam_window as gw
from avio.backend.problem import MODES, SolveConfig
from avio.backend.torch_ba import TorchWindow, preintegrate_window, window_gauss_newton
from avio.eval.synthetic_windows import PRESETS, make_synthetic_window
from avio.timing import sample_times


@dataclass
class Timing:
    """Minimum wall and CPU time (ms) of a repeated call."""

    wall_ms: float
    cpu_ms: float


def time_call(fn: Callable[[], object], repeats: int) -> Timing:
    """Run ``fn`` ``repeats`` times (after one warm-up call); the minimum wall and CPU times."""
    wall, cpu = sample_times(fn, repeats)
    return Timing(min(wall), min(cpu))


def _torch_step(window, config: SolveConfig, repeats: int) -> tuple[Timing, Timing]:  # noqa: ANN001
    """Forward and backward timings of the torch GN (backward timed on its own)."""
    fwd, bwd = [], []
    for _ in range(repeats + 1):
        tw = TorchWindow.from_window(window, random_walk=config.mode == "random_walk")
        for x in (tw.target_uv, tw.weight, tw.bias_pred_acc, tw.bias_pred_gyro):
            x.requires_grad_(True)
        w0, c0 = time.perf_counter(), time.process_time()
        sol = window_gauss_newton(tw, config)
        w1, c1 = time.perf_counter(), time.process_time()
        loss = sol.t_wb.square().sum() + sol.inv_depth.sum() + sol.v_w.square().sum()
        loss.backward()
        fwd.append((w1 - w0, c1 - c0))
        bwd.append((time.perf_counter() - w1, time.process_time() - c1))
    fwd, bwd = fwd[1:], bwd[1:]  # the first run warms up
    best = lambda r: Timing(1e3 * min(x[0] for x in r), 1e3 * min(x[1] for x in r))  # noqa: E731
    return best(fwd), best(bwd)


def profile_preset(preset: str, config: SolveConfig, repeats: int = 7,
                   reference: bool = False, seed: int = 0) -> dict[str, Timing]:
    """Timings of every part of one step on a synthetic window of ``preset``."""
    window = make_synthetic_window(seed, preset)
    out: dict[str, Timing] = {}

    def step(schur: bool) -> None:
        built = gw.build_graph(window, config)
        gw.gauss_newton(built, config.iters, config.damping, schur)

    out["gtsam step"] = time_call(lambda: step(True), repeats)
    out["  build"] = time_call(lambda: gw.build_graph(window, config), repeats)
    built = gw.build_graph(window, config)
    schur = built.schur
    out["  visual Schur (1 iter)"] = time_call(
        lambda: schur.reduce(window.R_wb, window.t_wb, window.inv_depth, config.damping),
        repeats)
    out["  IMU/prior linearise (1 iter)"] = time_call(
        lambda: built.other.linearize(built.states), repeats)
    if reference:
        out["gtsam step (reference)"] = time_call(lambda: step(False), repeats)
    tw = TorchWindow.from_window(window)
    out["torch preintegration (no grad)"] = time_call(lambda: preintegrate_window(tw), repeats)
    out["torch GN forward"], out["torch GN backward"] = _torch_step(window, config, repeats)
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the timing table of each preset."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", nargs="+", default=["cpu", "full"], choices=sorted(PRESETS))
    ap.add_argument("--mode", default="learned", choices=MODES)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--reference", action="store_true", help="also time schur=False")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    config = SolveConfig(mode=args.mode)
    for preset in args.preset:
        print(f"{preset} ({args.mode}): ms, min over {args.repeats}   wall     cpu")
        for name, t in profile_preset(preset, config, args.repeats, args.reference).items():
            print(f"  {name:34s} {t.wall_ms:8.1f} {t.cpu_ms:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
