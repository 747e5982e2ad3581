"""IMU, bias-prior and gauge-prior terms of the torch replica, with GTSAM's Jacobians.

The ImuFactor error (``avio.imu.residuals.imu_residual``, GTSAM's component-wise error mode that
``avio.imu.params.preintegration_params`` pins) with analytic Jacobians w.r.t. the GTSAM
perturbations (Pose3 right perturbation [rot, trans], additive velocity and bias). For that mode
GTSAM's Jacobians are the exact derivatives of the error: ``tests/test_backend_imu_jacobians.py``
checks every block against ``ImuFactor.linearize()`` and ``CombinedImuFactor.linearize()`` and
against autograd, so the replica solves the same linear systems. Everything is differentiable, so
gradients reach the preintegration (and through it the predicted bias).

Each term is returned as per-keyframe Jacobian blocks over the 15-dim keyframe state
[rot, trans, vel, b_acc, b_gyro] plus the (unwhitened) error and its information matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from avio.errors import ArgumentError
from avio.geometry import se3, so3
from avio.imu.preintegration import Preintegration
from avio.imu.residuals import residual_covariance

STATE = 15


@dataclass
class PairTerm:
    """Error e (B, m) between keyframes i and j, Jacobians (B, m, 15) and information (B, m, m)."""

    i: torch.Tensor  # (B,) long
    j: torch.Tensor  # (B,) long
    e: torch.Tensor
    J_i: torch.Tensor
    J_j: torch.Tensor
    info: torch.Tensor


@dataclass
class UnaryTerm:
    """Error e (B, m) on keyframe k, Jacobian (B, m, 15) and information (B, m, m)."""

    k: torch.Tensor
    e: torch.Tensor
    J: torch.Tensor
    info: torch.Tensor


def _imu_error_and_jacobian(R_i, p_i, v_i, R_j, p_j, v_j, ba_i, bg_i, pre: Preintegration,
                            gravity):
    """ImuFactor error (B, 9) and its Jacobian (B, 9, 24) w.r.t. [xi_i, dv_i, xi_j, dv_j, db_i].

    Analytic derivatives of the component-wise error (first order in the perturbations):
    e_R = Log(R_j^T R_i dR(b)), e_p = R_j^T (p_pred - p_j), e_v = R_j^T (v_pred - v_j).
    """
    Bn = R_i.shape[0]
    dtype, dev = R_i.dtype, R_i.device
    dba = (ba_i - pre.bias_acc)[..., None]
    dbg = (bg_i - pre.bias_gyro)[..., None]
    theta_c = pre.theta + (pre.J_R_bg @ dbg)[..., 0]
    if pre.scheme != "tangent":
        raise ArgumentError("the GTSAM-equal Jacobians are those of the tangent preintegration")
    dR = so3.exp(theta_c)
    dp = pre.dp + (pre.J_p_ba @ dba + pre.J_p_bg @ dbg)[..., 0]
    dv = pre.dv + (pre.J_v_ba @ dba + pre.J_v_bg @ dbg)[..., 0]
    T = pre.dt[..., None]
    g = torch.as_tensor(gravity, dtype=dtype, device=dev)
    RjT = R_j.transpose(-1, -2)
    RjTRi = RjT @ R_i
    E = RjTRi @ dR
    e_R = so3.log(E)
    p_pred = p_i + v_i * T + 0.5 * g * T * T + (R_i @ dp[..., None])[..., 0]
    v_pred = v_i + g * T + (R_i @ dv[..., None])[..., 0]
    e_p = (RjT @ (p_pred - p_j)[..., None])[..., 0]
    e_v = (RjT @ (v_pred - v_j)[..., None])[..., 0]
    Jl = so3.right_jacobian_inv(e_R)
    eye = torch.eye(3, dtype=dtype, device=dev).expand(Bn, 3, 3)
    z = torch.zeros(Bn, 3, 3, dtype=dtype, device=dev)
    Tm = T[..., None]
    rows_R = [Jl @ dR.transpose(-1, -2), z, z, -Jl @ E.transpose(-1, -2), z, z, z,
              Jl @ so3.right_jacobian(theta_c) @ pre.J_R_bg]
    rows_p = [-RjTRi @ so3.hat(dp), RjTRi, RjT * Tm, so3.hat(e_p), -eye, z,
              RjTRi @ pre.J_p_ba, RjTRi @ pre.J_p_bg]
    rows_v = [-RjTRi @ so3.hat(dv), z, RjT, so3.hat(e_v), z, -RjT,
              RjTRi @ pre.J_v_ba, RjTRi @ pre.J_v_bg]
    J = torch.cat([torch.cat(r, -1) for r in (rows_R, rows_p, rows_v)], -2)
    return torch.cat([e_R, e_p, e_v], -1), J


def imu_information(pre: Preintegration, combined_cov: torch.Tensor | None) -> torch.Tensor:
    """Information matrices (B, 9, 9) or (B, 15, 15) of the IMU terms (symmetrised inverse).

    They depend on the preintegration only, not on the states: compute once per window solve.
    """
    cov = residual_covariance(pre) if combined_cov is None else combined_cov
    info = torch.linalg.inv(cov)
    return 0.5 * (info + info.transpose(-1, -2))


def imu_terms(R: torch.Tensor, t: torch.Tensor, v: torch.Tensor, ba: torch.Tensor,
              bg: torch.Tensor, pre: Preintegration, gravity, combined_cov: torch.Tensor | None,
              info: torch.Tensor | None = None) -> PairTerm:
    """ImuFactor (``combined_cov`` None) or CombinedImuFactor terms of consecutive keyframes.

    ``combined_cov`` (B, 15, 15) is the CombinedImuFactor's noise covariance; its error appends
    b_i - b_j to the 9 ImuFactor rows (the sign the gtsam 4.3 wheel evaluates). ``info``:
    ``imu_information(pre, combined_cov)`` when already computed.
    """
    if info is None:
        info = imu_information(pre, combined_cov)
    K = R.shape[0]
    i = torch.arange(K - 1, device=R.device)
    j = i + 1
    e9, J = _imu_error_and_jacobian(R[i], t[i], v[i], R[j], t[j], v[j], ba[i], bg[i], pre,
                                    gravity)
    Bn = K - 1
    dtype, dev = R.dtype, R.device
    z6 = torch.zeros(Bn, 9, 6, dtype=dtype, device=dev)
    J_i = torch.cat([J[:, :, 0:9], J[:, :, 18:24]], -1)  # [xi_i, v_i, b_i]
    J_j = torch.cat([J[:, :, 9:18], z6], -1)  # [xi_j, v_j]
    if combined_cov is None:
        return PairTerm(i, j, e9, J_i, J_j, info)
    eye6 = torch.eye(6, dtype=dtype, device=dev).expand(Bn, 6, 6)
    z69 = torch.zeros(Bn, 6, 9, dtype=dtype, device=dev)
    J_i = torch.cat([J_i, torch.cat([z69, eye6], -1)], -2)
    J_j = torch.cat([J_j, torch.cat([z69, -eye6], -1)], -2)
    db = torch.cat([ba[i] - ba[j], bg[i] - bg[j]], -1)
    return PairTerm(i, j, torch.cat([e9, db], -1), J_i, J_j, info)


def bias_prior_terms(ba: torch.Tensor, bg: torch.Tensor, ba_hat: torch.Tensor,
                     bg_hat: torch.Tensor, sigma_acc: float, sigma_gyro: float) -> UnaryTerm:
    """Learned-bias prior b_k - b_hat_k with diagonal sigmas on every keyframe (Eq. 11-12)."""
    K = ba.shape[0]
    dtype, dev = ba.dtype, ba.device
    e = torch.cat([ba - ba_hat, bg - bg_hat], -1)
    J = torch.zeros(K, 6, STATE, dtype=dtype, device=dev)
    J[:, :, 9:15] = torch.eye(6, dtype=dtype, device=dev)
    s = torch.tensor([sigma_acc] * 3 + [sigma_gyro] * 3, dtype=dtype, device=dev)
    info = torch.diag(1.0 / s**2).expand(K, 6, 6)
    return UnaryTerm(torch.arange(K, device=dev), e, J, info)


def bias_chain_terms(ba: torch.Tensor, bg: torch.Tensor, dt: torch.Tensor,
                     acc_rw: float, gyro_rw: float) -> PairTerm:
    """Between-bias factors b_{k+1} - b_k of consecutive keyframes (GTSAM
    BetweenFactor<ConstantBias>, zero measurement), sigma = rw density * sqrt(dt_k)."""
    K = ba.shape[0]
    dtype, dev = ba.dtype, ba.device
    i = torch.arange(K - 1, device=dev)
    j = i + 1
    b = torch.cat([ba, bg], -1)
    eye = torch.eye(6, dtype=dtype, device=dev)
    J_i = torch.zeros(K - 1, 6, STATE, dtype=dtype, device=dev)
    J_j = torch.zeros(K - 1, 6, STATE, dtype=dtype, device=dev)
    J_i[:, :, 9:15], J_j[:, :, 9:15] = -eye, eye
    dens = torch.tensor([acc_rw] * 3 + [gyro_rw] * 3, dtype=dtype, device=dev)
    var = dens**2 * dt.to(dtype).clamp_min(1e-9)[:, None]
    return PairTerm(i, j, b[j] - b[i], J_i, J_j, torch.diag_embed(1.0 / var))


def pose_prior_term(R: torch.Tensor, t: torch.Tensor, R0: torch.Tensor, t0: torch.Tensor,
                    sigmas: torch.Tensor | None = None, info: torch.Tensor | None = None
                    ) -> UnaryTerm:
    """GTSAM PriorFactor<Pose3>: e = Logmap(T0^-1 T), J = LogmapDerivative(e) (= Jr(e)^-1);
    weighted by diagonal ``sigmas`` or a full 6x6 ``info`` (one of the two)."""
    if (sigmas is None) == (info is None):
        raise ArgumentError("pose_prior_term takes sigmas or info, not both or neither")
    e = se3.local_coordinates(R0, t0, R, t)
    Jp = torch.linalg.inv(se3.expmap_derivative(e))
    J = torch.zeros(6, STATE, dtype=R.dtype, device=R.device)
    J[:, 0:6] = Jp
    if info is None:
        info = torch.diag(1.0 / sigmas**2)
    return UnaryTerm(torch.zeros(1, dtype=torch.long, device=R.device), e[None], J[None],
                     info[None])


def vector_prior_term(x: torch.Tensor, x0: torch.Tensor, sigmas: torch.Tensor, col: int,
                      k: int = 0) -> UnaryTerm:
    """PriorFactor on a vector block of keyframe k's state starting at column ``col``."""
    m = x.shape[-1]
    J = torch.zeros(m, STATE, dtype=x.dtype, device=x.device)
    J[:, col:col + m] = torch.eye(m, dtype=x.dtype, device=x.device)
    info = torch.diag(1.0 / sigmas**2)
    return UnaryTerm(torch.full((1,), k, dtype=torch.long, device=x.device), (x - x0)[None],
                     J[None], info[None])
