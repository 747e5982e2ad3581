"""Differentiable torch replica of the back end's Gauss-Newton steps (visual-only and VIBA).

Same residuals, weights, Jacobians, damping and retractions as the GTSAM window
(``avio.backend.gtsam_window``): GTSAM Pose3 right perturbation [rot, trans] retracted with
Expmap, additive inverse depths, a Schur complement over the inverse depths and a Cholesky solve
of the reduced system. Device- and dtype-agnostic; gradients flow to the edge targets, the
weights (confidences) and every other input.

Gauge in the visual-only mode: the poses of frames ``< n_fixed`` are held fixed (DPVO fixes the
poses before ``t0``); with ``n_fixed=1`` the monocular scale is only held by the damping and the
inverse-depth initialisation, with ``n_fixed=2`` it is fixed by the first two poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import torch

from avio.backend.imu_jacobians import (
    bias_chain_terms,
    bias_prior_terms,
    imu_information,
    imu_terms,
    pose_prior_term,
    vector_prior_term,
)
from avio.backend.problem import SolveConfig, first_pose_information
from avio.backend.schur import schur_solve
from avio.backend.visual_terms import (
    EdgeIndex,
    NormalEquations,
    edge_index,
    linearize_edges,
    visual_blocks,
    visual_normal_equations,
)
from avio.backend.window import ImuConfig, MarginalPrior, Window
from avio.errors import ArgumentError, ConfigError
from avio.factors.keys import B, V, X
from avio.geometry import se3
from avio.geometry.projection import MARGIN_PX, MIN_DEPTH
from avio.imu.preintegration import Preintegration, preintegrate


def _check_visual_inputs(R_wb: torch.Tensor, t_wb: torch.Tensor, inv_depth: torch.Tensor,
                         patch_uv: torch.Tensor, patch_frame: torch.Tensor,
                         edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                         target_uv: torch.Tensor, weight: torch.Tensor) -> None:
    """Raise ValueError on inconsistent shapes or out-of-range indices."""
    F, P, E = R_wb.shape[0], inv_depth.shape[0], edge_patch.shape[0]
    checks = [
        (R_wb.shape == (F, 3, 3), f"R_wb must be (F,3,3), got {tuple(R_wb.shape)}"),
        (t_wb.shape == (F, 3), f"t_wb must be ({F},3), got {tuple(t_wb.shape)}"),
        (patch_uv.shape == (P, 2), f"patch_uv must be ({P},2), got {tuple(patch_uv.shape)}"),
        (patch_frame.shape == (P,), f"patch_frame must be ({P},)"),
        (edge_dst.shape == (E,), f"edge_dst must be ({E},)"),
        (target_uv.shape == (E, 2), f"target_uv must be ({E},2)"),
        (weight.shape == (E, 2), f"weight must be ({E},2)"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ArgumentError(msg)
    if E and (int(edge_patch.min()) < 0 or int(edge_patch.max()) >= P):
        raise ArgumentError("edge_patch index out of range")
    if E and (int(edge_dst.min()) < 0 or int(edge_dst.max()) >= F):
        raise ArgumentError("edge_dst index out of range")
    if P and (int(patch_frame.min()) < 0 or int(patch_frame.max()) >= F):
        raise ArgumentError("patch_frame index out of range")


def visual_gauss_newton(
    R_wb: torch.Tensor, t_wb: torch.Tensor, inv_depth: torch.Tensor,
    patch_uv: torch.Tensor, patch_frame: torch.Tensor,
    edge_patch: torch.Tensor, edge_dst: torch.Tensor,
    target_uv: torch.Tensor, weight: torch.Tensor,
    intrinsics: torch.Tensor, T_bc: torch.Tensor,
    n_fixed: int = 1, iters: int = 2, damping: float = 1e-4,
    image_size: tuple[float, float] | None = None,
    min_depth: float = MIN_DEPTH, margin: float = MARGIN_PX,
    solve_dtype: torch.dtype | None = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run ``iters`` damped GN steps on poses and inverse depths; return (R_wb, t_wb, inv_depth).

    Minimises 0.5 sum_e w_e * |target_uv_e - reproject(e)|^2 (per-axis weights ``weight``).
    Frames ``< n_fixed`` are held fixed. Edges behind the target camera (closer than
    ``min_depth``) or projecting more than ``margin`` px outside the image (``image_size`` =
    (width, height), default twice the principal point) are masked at each iteration.
    The normal equations are assembled and solved in ``solve_dtype`` (float64 by default: in
    float32 the Schur complement of a monocular window loses all digits to cancellation);
    ``None`` keeps the input dtype. States and Jacobians stay in the input dtype.
    """
    _check_visual_inputs(R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst,
                         target_uv, weight)
    F, P = R_wb.shape[0], inv_depth.shape[0]
    free = torch.arange(F * 6, device=R_wb.device) >= n_fixed * 6
    index = edge_index(patch_frame, edge_patch, edge_dst, F, P) if iters else None
    for _ in range(iters):
        lin = linearize_edges(R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch,
                              edge_dst, target_uv, intrinsics, T_bc, image_size,
                              min_depth, margin)
        sd = solve_dtype or lin.residual.dtype
        ne = visual_normal_equations(lin.to(sd), weight.to(sd), patch_frame, edge_patch,
                                     edge_dst, F, P, index=index)
        dx, dd = schur_solve(ne, free, damping)
        R_wb, t_wb = se3.retract(R_wb, t_wb, dx.view(F, 6).to(R_wb.dtype))
        inv_depth = inv_depth + dd.to(inv_depth.dtype)
    return R_wb, t_wb, inv_depth


def visual_cost(
    R_wb: torch.Tensor, t_wb: torch.Tensor, inv_depth: torch.Tensor,
    patch_uv: torch.Tensor, patch_frame: torch.Tensor,
    edge_patch: torch.Tensor, edge_dst: torch.Tensor,
    target_uv: torch.Tensor, weight: torch.Tensor,
    intrinsics: torch.Tensor, T_bc: torch.Tensor,
    image_size: tuple[float, float] | None = None,
    min_depth: float = MIN_DEPTH, margin: float = MARGIN_PX,
) -> torch.Tensor:
    """0.5 * weighted squared reprojection error over the valid edges (the GN objective)."""
    lin = linearize_edges(R_wb, t_wb, inv_depth, patch_uv, patch_frame, edge_patch, edge_dst,
                          target_uv, intrinsics, T_bc, image_size, min_depth, margin)
    w = weight * lin.valid[:, None].to(weight.dtype)
    return 0.5 * (w * lin.residual ** 2).sum()


# --------------------------------------------------------------------------------------------
# Visual-inertial mode: the full window, the same problem as ``gtsam_window.build_graph``.
# --------------------------------------------------------------------------------------------

@dataclass
class TorchWindow:
    """The window as tensors (one dtype and device); leaves may require grad for learning."""

    R_wb: torch.Tensor
    t_wb: torch.Tensor
    v_w: torch.Tensor
    bias_acc: torch.Tensor
    bias_gyro: torch.Tensor
    inv_depth: torch.Tensor
    patch_uv: torch.Tensor
    patch_frame: torch.Tensor
    edge_patch: torch.Tensor
    edge_dst: torch.Tensor
    target_uv: torch.Tensor
    weight: torch.Tensor
    intrinsics: torch.Tensor
    T_bc: torch.Tensor
    image_size: tuple[float, float]
    imu_acc: torch.Tensor
    imu_gyro: torch.Tensor
    imu_dt: torch.Tensor
    imu_mask: torch.Tensor
    bias_pred_acc: torch.Tensor
    bias_pred_gyro: torch.Tensor
    imu: ImuConfig
    prior: MarginalPrior | None = None  # numpy, constant
    combined_cov: torch.Tensor | None = None  # (K-1, 15, 15) random-walk mode noise
    zero_velocity: torch.Tensor | None = None  # (K,) bool, keyframes held to zero velocity

    @staticmethod
    def from_window(window: Window, dtype: torch.dtype = torch.float64,
                    device: torch.device | str = "cpu", random_walk: bool = False
                    ) -> TorchWindow:
        """Tensors of a Window; in random-walk mode the CombinedImuFactor covariances too.

        The random-walk covariance (bias random walk inside the preintegration covariance) is
        taken from GTSAM's ``PreintegratedCombinedMeasurements`` (no torch twin yet); it is a
        constant, as nothing is learned in that mode.
        """
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=device)  # noqa: E731
        i = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.long, device=device)  # noqa: E731
        cov = None
        if random_walk and window.n_frames > 1:
            cov = f(np.stack([combined_covariance(window, k)
                              for k in range(window.n_frames - 1)]))
        return TorchWindow(
            f(window.R_wb), f(window.t_wb), f(window.v_w), f(window.bias_acc),
            f(window.bias_gyro), f(window.inv_depth), f(window.patch_uv), i(window.patch_frame),
            i(window.edge_patch), i(window.edge_dst), f(window.target_uv), f(window.weight),
            f(window.intrinsics), f(window.T_bc),
            (float(window.image_size[0]), float(window.image_size[1])),
            f(window.imu_acc), f(window.imu_gyro), f(window.imu_dt),
            torch.as_tensor(np.asarray(window.imu_mask), dtype=torch.bool, device=device),
            f(window.bias_pred_acc), f(window.bias_pred_gyro), window.imu, window.prior, cov,
            None if window.zero_velocity is None
            else torch.as_tensor(np.asarray(window.zero_velocity), dtype=torch.bool,
                                 device=device))


def combined_covariance(window: Window, k: int) -> np.ndarray:
    """Noise covariance (15, 15) of interval k's CombinedImuFactor, as GTSAM builds it."""
    # Imported here: the torch replica loads without the GTSAM window and its C++ extension
    # (pre-training imports it; a checkout without a build must still train).
    from avio.backend.gtsam_window import make_pim

    pim = make_pim(window, k, combined=True)
    return np.asarray(gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), pim)
                      .noiseModel().covariance())


@dataclass
class TorchSolution:
    """States after the GN iterations (tensors) and the final cost 0.5 sum |e|^2_info."""

    R_wb: torch.Tensor
    t_wb: torch.Tensor
    v_w: torch.Tensor
    bias_acc: torch.Tensor
    bias_gyro: torch.Tensor
    inv_depth: torch.Tensor


def _scatter_pair(Hb: torch.Tensor, gb: torch.Tensor, K: int, term) -> torch.Tensor:
    """Add J^T info J and -J^T info e of pair terms into block H (K*K,15,15), g (K,15)."""
    LJi, LJj = term.info @ term.J_i, term.info @ term.J_j
    Le = (term.info @ term.e[..., None])[..., 0]
    JiT, JjT = term.J_i.transpose(1, 2), term.J_j.transpose(1, 2)
    Hb = Hb.index_add(0, term.i * K + term.i, JiT @ LJi)
    Hb = Hb.index_add(0, term.j * K + term.j, JjT @ LJj)
    Hij = JiT @ LJj
    Hb = Hb.index_add(0, term.i * K + term.j, Hij)
    Hb = Hb.index_add(0, term.j * K + term.i, Hij.transpose(1, 2))
    gb = gb.index_add(0, term.i, -(JiT @ Le[..., None])[..., 0])
    gb = gb.index_add(0, term.j, -(JjT @ Le[..., None])[..., 0])
    return Hb, gb


def _scatter_unary(Hb: torch.Tensor, gb: torch.Tensor, K: int, term) -> torch.Tensor:
    """Add J^T info J and -J^T info e of unary terms."""
    JT = term.J.transpose(1, 2)
    Hb = Hb.index_add(0, term.k * K + term.k, JT @ term.info @ term.J)
    gb = gb.index_add(0, term.k, -(JT @ (term.info @ term.e[..., None]))[..., 0])
    return Hb, gb


def _term_cost(term) -> torch.Tensor:
    return 0.5 * (term.e[..., None, :] @ term.info @ term.e[..., :, None]).sum()


def _marginal_prior_term(prior: MarginalPrior, R, t, v, ba, bg):
    """e = A delta - b (LinearContainerFactor), J = A, on the prior's frames."""
    dtype, dev = R.dtype, R.device
    f = lambda a: torch.as_tensor(a, dtype=dtype, device=dev)  # noqa: E731
    fr = torch.as_tensor(prior.frames, dtype=torch.long, device=dev)
    loc = se3.local_coordinates(f(prior.R_lin), f(prior.t_lin), R[fr], t[fr])
    delta = torch.cat([loc, v[fr] - f(prior.v_lin), ba[fr] - f(prior.ba_lin),
                       bg[fr] - f(prior.bg_lin)], -1).reshape(-1)
    A = f(prior.A)
    return fr, A, A @ delta - f(prior.b)


def preintegrate_window(tw: TorchWindow) -> Preintegration | None:
    """Preintegration of every interval at the predicted bias of its first keyframe."""
    if tw.R_wb.shape[0] < 2:
        return None
    return preintegrate(tw.imu_acc, tw.imu_gyro, tw.imu_dt, tw.bias_pred_acc[:-1],
                        tw.bias_pred_gyro[:-1], tw.imu.noise, mask=tw.imu_mask)


def window_gauss_newton(tw: TorchWindow, config: SolveConfig,
                        pre: Preintegration | None = None) -> TorchSolution:
    """``config.iters`` damped GN steps on the window in ``config.mode`` (visual or IMU modes).

    Same factors, Jacobians, damping and retractions as ``gtsam_window.solve_window``; the
    preintegration is done once at the predicted bias (never re-integrated); pass ``pre``
    (``preintegrate_window(tw)``) when the tracking loop already has it.
    """
    K = tw.R_wb.shape[0]
    R, t, v, ba, bg, d = tw.R_wb, tw.t_wb, tw.v_w, tw.bias_acc, tw.bias_gyro, tw.inv_depth
    if config.mode == "visual":
        if tw.prior is not None:
            raise ConfigError("visual mode does not take a marginalisation prior (IMU states)")
        R, t, d = visual_gauss_newton(R, t, d, tw.patch_uv, tw.patch_frame, tw.edge_patch,
                                      tw.edge_dst, tw.target_uv, tw.weight, tw.intrinsics,
                                      tw.T_bc, config.n_fixed, config.iters, config.damping,
                                      tw.image_size)
        return TorchSolution(R, t, v, ba, bg, d)
    if config.mode == "random_walk" and tw.combined_cov is None and K > 1:
        raise ConfigError("random-walk mode needs TorchWindow.from_window(..., random_walk=True)")
    if pre is None:
        pre = preintegrate_window(tw)
    R0, t0, v0, ba0, bg0 = R[0].detach(), t[0].detach(), v[0].detach(), ba[0], bg[0]
    ba0, bg0 = ba0.detach(), bg0.detach()
    free = torch.ones(K * 15, dtype=torch.bool, device=R.device)
    index = edge_index(tw.patch_frame, tw.edge_patch, tw.edge_dst, K, d.shape[0])
    info = None
    if K > 1:
        info = imu_information(pre, tw.combined_cov if config.mode == "random_walk" else None)
    for _ in range(config.iters):
        ne = _vi_system(tw, config, pre, R, t, v, ba, bg, d, (R0, t0, v0, ba0, bg0),
                        index, info)
        dx, dd = schur_solve(ne.to(torch.float64), free, config.damping)  # float64 solve
        dx, dd = dx.to(R.dtype).view(K, 15), dd.to(d.dtype)
        R, t = se3.retract(R, t, dx[:, 0:6])
        v, ba, bg = v + dx[:, 6:9], ba + dx[:, 9:12], bg + dx[:, 12:15]
        d = d + dd
    return TorchSolution(R, t, v, ba, bg, d)


def window_cost(tw: TorchWindow, config: SolveConfig, sol: TorchSolution) -> torch.Tensor:
    """Total cost 0.5 sum |e|^2_info of the window's factors at ``sol`` (GTSAM graph error).

    The first-keyframe priors are centred on the window's initial keyframe-0 state.
    """
    if config.mode == "visual":
        return visual_cost(sol.R_wb, sol.t_wb, sol.inv_depth, tw.patch_uv, tw.patch_frame,
                           tw.edge_patch, tw.edge_dst, tw.target_uv, tw.weight, tw.intrinsics,
                           tw.T_bc, tw.image_size)
    pre = preintegrate_window(tw)
    first = (tw.R_wb[0], tw.t_wb[0], tw.v_w[0], tw.bias_acc[0], tw.bias_gyro[0])
    ne = _vi_system(tw, config, pre, sol.R_wb, sol.t_wb, sol.v_w, sol.bias_acc,
                    sol.bias_gyro, sol.inv_depth, first)
    return ne.cost


def _vi_system(tw: TorchWindow, config: SolveConfig, pre, R, t, v, ba, bg, d, first,
               index: EdgeIndex | None = None, imu_info: torch.Tensor | None = None
               ) -> NormalEquations:
    """Normal equations of the full window at one linearisation point (15 dims / keyframe)."""
    K, P = R.shape[0], d.shape[0]
    if index is None:
        index = edge_index(tw.patch_frame, tw.edge_patch, tw.edge_dst, K, P)
    lin = linearize_edges(R, t, d, tw.patch_uv, tw.patch_frame, tw.edge_patch, tw.edge_dst,
                          tw.target_uv, tw.intrinsics, tw.T_bc, tw.image_size)
    vb = visual_blocks(lin, tw.weight, tw.edge_patch, index)
    # Embed the 6-dim pose blocks into the 15-dim keyframe states (pose first).
    Hb = torch.nn.functional.pad(0.5 * (vb.Hb + vb.Hb.view(K, K, 6, 6).transpose(0, 1)
                                        .transpose(-1, -2).reshape(K * K, 6, 6)), (0, 9, 0, 9))
    gb = torch.nn.functional.pad(vb.gb, (0, 9))
    cost = vb.cost
    if K > 1:
        cov = tw.combined_cov if config.mode == "random_walk" else None
        term = imu_terms(R, t, v, ba, bg, pre, tw.imu.noise.gravity_vector, cov, imu_info)
        Hb, gb = _scatter_pair(Hb, gb, K, term)
        cost = cost + _term_cost(term)
        if config.bias_chain:
            noise = tw.imu.noise
            term = bias_chain_terms(ba, bg, pre.dt, noise.acc_random_walk,
                                    noise.gyro_random_walk)
            Hb, gb = _scatter_pair(Hb, gb, K, term)
            cost = cost + _term_cost(term)
    unary = []
    if config.mode == "learned":
        unary.append(bias_prior_terms(ba, bg, tw.bias_pred_acc, tw.bias_pred_gyro,
                                      tw.imu.bias_prior_sigma_acc, tw.imu.bias_prior_sigma_gyro))
    if tw.zero_velocity is not None:
        sig = torch.full((3,), config.zero_velocity_sigma, dtype=R.dtype, device=R.device)
        for k in torch.nonzero(tw.zero_velocity).reshape(-1).tolist():
            unary.append(vector_prior_term(v[k], torch.zeros_like(v[k]), sig, 6, k))
    if tw.prior is None:
        R0, t0, v0, ba0, bg0 = first
        f = lambda x: torch.tensor(x, dtype=R.dtype, device=R.device)  # noqa: E731
        info = torch.as_tensor(first_pose_information(config, R0.detach().cpu().numpy()),
                               dtype=R.dtype, device=R.device)
        unary.append(pose_prior_term(R[0], t[0], R0, t0, info=info))
        unary.append(vector_prior_term(v[0], v0, f([config.first_vel_sigma] * 3), 6))
        if config.mode == "random_walk":
            unary.append(vector_prior_term(torch.cat([ba[0], bg[0]]), torch.cat([ba0, bg0]),
                                           f([config.first_bias_acc_sigma] * 3
                                             + [config.first_bias_gyro_sigma] * 3), 9))
    for term in unary:
        Hb, gb = _scatter_unary(Hb, gb, K, term)
        cost = cost + _term_cost(term)
    H_xx = Hb.view(K, K, 15, 15).permute(0, 2, 1, 3).reshape(K * 15, K * 15)
    g_x = gb.reshape(K * 15)
    if tw.prior is not None:
        fr, A, e = _marginal_prior_term(tw.prior, R, t, v, ba, bg)
        cols = (fr[:, None] * 15 + torch.arange(15, device=R.device)).reshape(-1)
        H_xx = H_xx.index_put((cols[:, None], cols[None, :]), A.T @ A, accumulate=True)
        g_x = g_x.index_put((cols,), -(A.T @ e), accumulate=True)
        cost = cost + 0.5 * (e * e).sum()
    rows = (torch.arange(K, device=R.device)[:, None] * 15
            + torch.arange(6, device=R.device)).reshape(-1)
    H_xd = vb.H_xd.permute(0, 2, 1).reshape(K * 6, P)  # the pose rows only
    return NormalEquations(H_xx, H_xd, vb.H_dd, g_x, vb.g_d, cost, xd_rows=rows)
