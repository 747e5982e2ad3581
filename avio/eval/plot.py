"""Trajectory plot: top view (x-y) and height over time, estimate against ground truth (PNG);
the map's top view with the trajectories (``plot_map``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from evo.core import metrics
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from avio.eval.metrics import Align, associate_and_align
from avio.eval.trajectory import Trajectory
from avio.io_utils import atomic_write_with


def plot_trajectory(
    path_png: str | Path,
    est: Trajectory,
    gt: Trajectory | None = None,
    align: Align = "se3",
    title: str | None = None,
) -> Path:
    """Write a two-panel PNG; with ground truth the estimate is first aligned to it (evo).

    ``est``/``gt`` are anything with ``t_ns``, ``p_wb`` and ``R_wb`` (Trajectory, GroundTruth).
    The title gets the ATE RMSE when ground truth is given. Written atomically.
    """
    return plot_trajectories(path_png, {"estimate": est}, gt, align, title)


def plot_trajectories(
    path_png: str | Path,
    estimates: dict[str, Trajectory],
    gt: Trajectory | None = None,
    align: Align = "se3",
    title: str | None = None,
) -> Path:
    """:func:`plot_trajectory` of several named estimates in one figure (e.g. before and after
    adaptation), each aligned to the ground truth on its own."""
    path_png = Path(path_png)
    fig = Figure(figsize=(11, 4.8))
    FigureCanvasAgg(fig)  # Agg canvas: no display, no pyplot global state
    ax_xy, ax_z = fig.subplots(1, 2, width_ratios=(1.2, 1))
    t0 = min(e.t_ns[0] for e in estimates.values())
    t0_s = float(t0) * 1e-9
    if gt is not None:
        t0_s = min(float(gt.t_ns[0]), float(t0)) * 1e-9
        g = gt.p_wb
        ax_xy.plot(g[:, 0], g[:, 1], "k-", lw=1.2, label="ground truth")
        ax_z.plot(gt.t_ns * 1e-9 - t0_s, g[:, 2], "k-", lw=1.2, label="ground truth")
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    for k, (name, est) in enumerate(estimates.items()):
        color = colors[k % len(colors)]
        label = name
        if gt is not None:
            ref, est_al, _ = associate_and_align(est.t_ns, est.p_wb, est.R_wb, gt, align)
            p_est, t_est = est_al.positions_xyz, est_al.timestamps
            ape = metrics.APE(metrics.PoseRelation.translation_part)
            ape.process_data((ref, est_al))
            rmse = ape.get_statistic(metrics.StatisticsType.rmse)
            label = f"{name} ({align}-aligned, ATE RMSE {rmse:.3f} m)"
        else:
            p_est, t_est = est.p_wb, est.t_ns * 1e-9
        ax_xy.plot(p_est[:, 0], p_est[:, 1], "-", color=color, lw=1.2, label=label)
        ax_xy.plot(p_est[:1, 0], p_est[:1, 1], "o", color=color, ms=4)
        ax_z.plot(t_est - t0_s, p_est[:, 2], "-", color=color, lw=1.2, label=name)
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="top view")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(alpha=0.3)
    ax_xy.legend(loc="best", fontsize=8)
    ax_z.set(xlabel="time [s]", ylabel="z [m]", title="height")
    ax_z.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    atomic_write_with(path_png, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    return path_png


def plot_map(
    path_png: str | Path,
    xyz: np.ndarray,
    est: Trajectory,
    gt: Trajectory | None = None,
    align: Align = "se3",
    title: str | None = None,
) -> Path:
    """Top view (x-y) of map points ``xyz`` (N,3, coloured by height) with the estimated
    trajectory; with ground truth both are first aligned to it as the estimate aligns (evo),
    and it is drawn too. The view spans the trajectories and the central 98 % of the points.
    Written atomically."""
    path_png = Path(path_png)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    p_est = est.p_wb
    fig = Figure(figsize=(7.5, 6.5))
    FigureCanvasAgg(fig)  # Agg canvas: no display, no pyplot global state
    ax = fig.subplots()
    if gt is not None:
        _, est_al, info = associate_and_align(est.t_ns, est.p_wb, est.R_wb, gt, align)
        R_a, t_a, s = np.asarray(info["rotation"]), np.asarray(info["translation"]), info["scale"]
        xyz, p_est = s * xyz @ R_a.T + t_a, est_al.positions_xyz
        ax.plot(gt.p_wb[:, 0], gt.p_wb[:, 1], "k-", lw=1.2, label="ground truth")
    if len(xyz):
        lo, hi = np.percentile(xyz[:, 2], [2, 98])
        sc = ax.scatter(xyz[:, 0], xyz[:, 1], c=np.clip(xyz[:, 2], lo, hi), s=2, cmap="viridis",
                        linewidths=0, label=f"map ({len(xyz)} points)")
        fig.colorbar(sc, ax=ax, label="height z [m]", shrink=0.8)
    ax.plot(p_est[:, 0], p_est[:, 1], "-", color="tab:red", lw=1.2,
            label="estimate" + (f" ({align}-aligned)" if gt is not None else ""))
    span = [p_est[:, :2]] + ([gt.p_wb[:, :2]] if gt is not None else [])
    if len(xyz):
        span.append(np.percentile(xyz[:, :2], [1, 99], axis=0))
    box = np.concatenate(span)
    pad = 0.05 * max(float(np.ptp(box[:, 0])), float(np.ptp(box[:, 1])), 0.1)
    ax.set(xlim=(box[:, 0].min() - pad, box[:, 0].max() + pad),
           ylim=(box[:, 1].min() - pad, box[:, 1].max() + pad),
           xlabel="x [m]", ylabel="y [m]", title=title or "map, top view")
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, markerscale=4)
    fig.tight_layout()
    atomic_write_with(path_png, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    return path_png
