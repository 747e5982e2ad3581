"""Run the GTSAM window and the torch replica from the same start and measure how they differ.

Used by ``scripts/compare_solvers.py`` and ``avio.eval.benchmark``: per window, both solvers
run ``config.iters`` GN iterations; the state differences, the timings (GTSAM: build +
linearise + solve; torch: forward, and backward of a scalar of the solution w.r.t. targets,
weights, predicted biases) and both final costs are collected.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from avio.backend.gtsam_window import solve_window
from avio.backend.problem import SolveConfig
from avio.backend.torch_ba import TorchWindow, window_cost, window_gauss_newton
from avio.backend.window import Window
from avio.geometry import so3

# Relative inverse-depth differences are taken w.r.t. max(|d|, floor): a patch driven through
# d = 0 (a point at infinity, e.g. an outlier) would otherwise divide by ~0.
INV_DEPTH_FLOOR = 1e-2  # 1/m, i.e. 100 m


@dataclass
class WindowComparison:
    """Differences and timings of one window."""

    trans_diff_m: float
    rot_diff_rad: float
    vel_diff_mps: float
    bias_diff: float
    invdepth_rel_diff: float
    gtsam_ms: float
    torch_ms: float
    torch_backward_ms: float
    gtsam_cost: float
    torch_cost: float


def compare_window(window: Window, config: SolveConfig, dtype: torch.dtype = torch.float64,
                   device: str = "cpu", backward: bool = True) -> WindowComparison:
    """Solve ``window`` with both back ends and compare the solutions."""
    g = solve_window(window, config)
    tw = TorchWindow.from_window(window, dtype, device, random_walk=config.mode == "random_walk")
    leaves = [tw.target_uv, tw.weight, tw.bias_pred_acc, tw.bias_pred_gyro]
    if backward:
        for x in leaves:
            x.requires_grad_(True)
    t0 = time.perf_counter()
    sol = window_gauss_newton(tw, config)
    if device != "cpu":
        torch.cuda.synchronize()
    torch_ms = (time.perf_counter() - t0) * 1e3
    back_ms = float("nan")
    if backward:
        loss = sol.t_wb.square().sum() + sol.inv_depth.sum() + sol.v_w.square().sum()
        t0 = time.perf_counter()
        loss.backward()
        if device != "cpu":
            torch.cuda.synchronize()
        back_ms = (time.perf_counter() - t0) * 1e3
    with torch.no_grad():
        cost = float(window_cost(tw, config, sol))
    o = g.window
    f = lambda x: x.detach().to("cpu", torch.float64).numpy()  # noqa: E731
    R_t = f(sol.R_wb)
    rot = so3.log(torch.as_tensor(np.swapaxes(o.R_wb, -1, -2) @ R_t)).norm(dim=-1)
    bias = max(np.abs(f(sol.bias_acc) - o.bias_acc).max(),
               np.abs(f(sol.bias_gyro) - o.bias_gyro).max())
    return WindowComparison(
        trans_diff_m=float(np.abs(f(sol.t_wb) - o.t_wb).max()),
        rot_diff_rad=float(rot.max()),
        vel_diff_mps=float(np.abs(f(sol.v_w) - o.v_w).max()),
        bias_diff=float(bias),
        invdepth_rel_diff=float((np.abs(f(sol.inv_depth) - o.inv_depth)
                                 / np.maximum(np.abs(o.inv_depth), INV_DEPTH_FLOOR)).max()),
        gtsam_ms=g.ms, torch_ms=torch_ms, torch_backward_ms=back_ms,
        gtsam_cost=g.cost, torch_cost=cost,
    )


def summarize(results: list[WindowComparison]) -> dict:
    """The JSON summary of ``scripts/compare_solvers.py``."""
    def mx(name: str) -> float:
        return float(max(getattr(r, name) for r in results))

    def med(name: str) -> float:
        return float(np.median([getattr(r, name) for r in results]))

    return {
        "windows": len(results),
        "max_trans_diff_m": mx("trans_diff_m"),
        "max_rot_diff_rad": mx("rot_diff_rad"),
        "max_vel_diff_mps": mx("vel_diff_mps"),
        "max_bias_diff": mx("bias_diff"),
        "max_invdepth_rel_diff": mx("invdepth_rel_diff"),
        "gtsam_ms_median": med("gtsam_ms"),
        "torch_ms_median": med("torch_ms"),
        "torch_backward_ms_median": med("torch_backward_ms"),
        "gtsam_final_cost": [r.gtsam_cost for r in results],
        "torch_final_cost": [r.torch_cost for r in results],
    }
