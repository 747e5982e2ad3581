"""IMU residuals (paper Eq. 8-10) with GTSAM's ImuFactor error, and the IMU loss (Eq. 15-18).

``imu_residual`` equals ``gtsam.ImuFactor(...).evaluateError`` (= ``unwhitenedError``) for the
parameters of ``avio.imu.params.preintegration_params``, which pin the component-wise NavState
chart: with the prediction ``R = R_i dR(b)``, ``p = p_i + v_i T + g T^2/2 + R_i dp(b)``,
``v = v_i + g T + R_i dv(b)`` the error is ``[Log(R_j^T R), R_j^T (p - p_j), R_j^T (v - v_j)]``,
order [rot, pos, vel]. The paper's Eq. 8-10 (frame i, measured minus preintegrated) have the
same norms; Eq. 10 is exactly the negated rotation row. Its whitening is ``residual_covariance``
(GTSAM's ``residualCovariance``, the factor's noise model).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from avio.errors import ArgumentError
from avio.geometry import so3
from avio.imu.preintegration import Preintegration


def _gravity(gravity: Sequence[float] | torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(gravity, dtype=like.dtype, device=like.device)


def _rotT(R: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return (R.transpose(-1, -2) @ x[..., None])[..., 0]


def imu_residual(
    R_i: torch.Tensor, p_i: torch.Tensor, v_i: torch.Tensor,
    R_j: torch.Tensor, p_j: torch.Tensor, v_j: torch.Tensor,
    pre: Preintegration, bias_acc: torch.Tensor, bias_gyro: torch.Tensor,
    gravity: Sequence[float] | torch.Tensor,
) -> torch.Tensor:
    """(B, 9) GTSAM ImuFactor error [rot, pos, vel] of states i, j (R (B,3,3), p, v (B,3)).

    The preintegration is corrected to first order from its own bias to ``bias_acc/gyro``
    (the bias state b_i), exactly as GTSAM does; it is never re-integrated.
    """
    dR, dp, dv = pre.corrected(bias_acc, bias_gyro)
    T = pre.dt[..., None]
    g = _gravity(gravity, p_i)
    R_pred = R_i @ dR
    p_pred = p_i + v_i * T + 0.5 * g * T * T + (R_i @ dp[..., None])[..., 0]
    v_pred = v_i + g * T + (R_i @ dv[..., None])[..., 0]
    r_rot = so3.log(R_j.transpose(-1, -2) @ R_pred)
    return torch.cat([r_rot, _rotT(R_j, p_pred - p_j), _rotT(R_j, v_pred - v_j)], -1)


def residual_covariance(pre: Preintegration) -> torch.Tensor:
    """(B, 9, 9) covariance of ``imu_residual`` (GTSAM ``pim.residualCovariance()``).

    It maps ``pre.cov`` into the residual chart: J = diag(Jr(theta), dR^T, dR^T) for the
    tangent scheme and diag(I, dR^T, dR^T) for the product scheme (no Coriolis).
    """
    B = pre.dt.shape[0]
    J = torch.zeros(B, 9, 9, dtype=pre.cov.dtype, device=pre.cov.device)
    if pre.scheme == "tangent":
        J[:, 0:3, 0:3] = so3.right_jacobian(pre.theta)
    else:
        J[:, 0:3, 0:3] = torch.eye(3, dtype=pre.cov.dtype, device=pre.cov.device)
    RT = pre.dR.transpose(-1, -2)
    J[:, 3:6, 3:6] = RT
    J[:, 6:9, 6:9] = RT
    return J @ pre.cov @ J.transpose(-1, -2)


def imu_loss_terms(
    R_i: torch.Tensor, p_i: torch.Tensor, v_i: torch.Tensor,
    R_j: torch.Tensor, p_j: torch.Tensor, v_j: torch.Tensor,
    pre: Preintegration, gravity: Sequence[float] | torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Paper Eq. 16-18 per interval: (L_p, L_v, L_R), each (B, 3), with the predicted bias.

    ``L_p = R_i^T (p_j - p_i - v_i T - g T^2/2) - dp``, ``L_v = R_i^T (v_j - v_i - g T) - dv``,
    ``L_R = Log(dR^T R_i^T R_j)`` (g = (0, 0, -9.81): the paper's ``+g^w`` is ours ``-g``).
    The preintegration is used as integrated (its own bias b-hat), so gradients flow into the
    bias network through dR, dp, dv.
    """
    T = pre.dt[..., None]
    g = _gravity(gravity, p_i)
    L_p = _rotT(R_i, p_j - p_i - v_i * T - 0.5 * g * T * T) - pre.dp
    L_v = _rotT(R_i, v_j - v_i - g * T) - pre.dv
    L_R = so3.log(pre.dR.transpose(-1, -2) @ R_i.transpose(-1, -2) @ R_j)
    return L_p, L_v, L_R


def imu_loss(
    R_i: torch.Tensor, p_i: torch.Tensor, v_i: torch.Tensor,
    R_j: torch.Tensor, p_j: torch.Tensor, v_j: torch.Tensor,
    pre: Preintegration, gravity: Sequence[float] | torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Scalar IMU loss L = L_p + L_v + L_R (Eq. 15), each the mean squared norm, weights 1.

    States are the optimised (VIBA) ones, or ground truth standing in for them; no bias term
    (the paper leaves Eq. 11-12 out of the loss). ``mask`` (B,) selects the intervals used.
    """
    L_p, L_v, L_R = imu_loss_terms(R_i, p_i, v_i, R_j, p_j, v_j, pre, gravity)
    per = (L_p * L_p).sum(-1) + (L_v * L_v).sum(-1) + (L_R * L_R).sum(-1)
    if mask is not None:
        m = mask.to(per.dtype)
        return (per * m).sum() / m.sum().clamp_min(1.0)
    return per.mean()


def combined_residual_covariance(pre: Preintegration) -> torch.Tensor:
    """(B, 15, 15) noise of GTSAM's CombinedImuFactor error [rot, pos, vel, b_acc, b_gyro].

    Needs ``preintegrate(..., combined=True)``. The navigation rows map as in
    ``residual_covariance``; the bias rows of gtsam 4.3's error are b_i - b_j, whose
    correlation with the navigation rows flips sign: J S cov S J^T, S = diag(I9, -I6).
    """
    if pre.cov_combined is None:
        raise ArgumentError("combined_residual_covariance needs preintegrate(..., combined=True)")
    B = pre.dt.shape[0]
    dtype, dev = pre.cov_combined.dtype, pre.cov_combined.device
    J = torch.zeros(B, 15, 15, dtype=dtype, device=dev)
    if pre.scheme == "tangent":
        J[:, 0:3, 0:3] = so3.right_jacobian(pre.theta)
    else:
        J[:, 0:3, 0:3] = torch.eye(3, dtype=dtype, device=dev)
    RT = pre.dR.transpose(-1, -2)
    J[:, 3:6, 3:6] = RT
    J[:, 6:9, 6:9] = RT
    J[:, 9:15, 9:15] = torch.eye(6, dtype=dtype, device=dev)
    S = torch.diag(torch.tensor([1.0] * 9 + [-1.0] * 6, dtype=dtype, device=dev))
    JS = J @ S
    return JS @ pre.cov_combined @ JS.transpose(-1, -2)
