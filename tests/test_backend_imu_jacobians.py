"""Torch IMU / prior Jacobians equal GTSAM's factor.linearize() block by block."""

from __future__ import annotations

import gtsam
import numpy as np
import torch

from avio.backend.gtsam_window import make_pim
from avio.backend.imu_jacobians import (
    _imu_error_and_jacobian,
    bias_prior_terms,
    imu_terms,
    pose_prior_term,
)
from avio.backend.torch_ba import combined_covariance
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window
from avio.factors.bias_prior import bias_prior_factor
from avio.factors.keys import B, V, X
from avio.geometry import se3
from avio.geometry.se3 import pose_to_gtsam
from avio.imu.preintegration import preintegrate
from avio.imu.residuals import imu_residual

T = torch.as_tensor


def _setup(seed: int):
    w = make_synthetic_window(seed, WindowPreset(3, 2, 1))
    w.bias_acc += np.array([0.03, -0.02, 0.01])  # away from the preintegration bias
    w.bias_gyro += np.array([-0.004, 0.002, 0.003])
    w.bias_acc[1] += 0.01
    values = gtsam.Values()
    for i in range(2):
        values.insert(X(i), pose_to_gtsam(w.R_wb[i], w.t_wb[i]))
        values.insert(V(i), w.v_w[i])
        values.insert(B(i), gtsam.imuBias.ConstantBias(w.bias_acc[i], w.bias_gyro[i]))
    pre = preintegrate(T(w.imu_acc[:1]), T(w.imu_gyro[:1]), T(w.imu_dt[:1]),
                       T(w.bias_pred_acc[:1]), T(w.bias_pred_gyro[:1]), w.imu.noise,
                       mask=T(w.imu_mask[:1]))
    return w, values, pre


def _unwhitened(factor, values) -> tuple[np.ndarray, np.ndarray]:
    A, b = factor.linearize(values).jacobian()
    R = np.linalg.cholesky(np.linalg.inv(factor.noiseModel().covariance())).T
    return np.linalg.solve(R, A), factor.unwhitenedError(values)


def _torch_blocks(w, pre, combined: bool):
    cov = T(combined_covariance(w, 0))[None] if combined else None
    term = imu_terms(T(w.R_wb[:2]), T(w.t_wb[:2]), T(w.v_w[:2]), T(w.bias_acc[:2]),
                     T(w.bias_gyro[:2]), pre, w.imu.noise.gravity_vector, cov)
    # GTSAM key order [x0, v0, x1, v1, b0 (, b1)] -> torch state columns.
    Ji, Jj = term.J_i[0].numpy(), term.J_j[0].numpy()
    blocks = [Ji[:, 0:6], Ji[:, 6:9], Jj[:, 0:6], Jj[:, 6:9], Ji[:, 9:15]]
    if combined:
        blocks.append(Jj[:, 9:15])
    return np.concatenate(blocks, 1), term.e[0].numpy(), term.info[0].numpy()


def test_imu_factor_blocks_equal_gtsam() -> None:
    for seed in (0, 1, 2):
        w, values, pre = _setup(seed)
        f = gtsam.ImuFactor(X(0), V(0), X(1), V(1), B(0), make_pim(w, 0))
        Jg, eg = _unwhitened(f, values)
        Jt, et, info = _torch_blocks(w, pre, combined=False)
        np.testing.assert_allclose(et, eg, atol=1e-12)
        np.testing.assert_allclose(Jt, Jg, atol=1e-10)
        cov_g = f.noiseModel().covariance()
        np.testing.assert_allclose(np.linalg.inv(info), cov_g, rtol=1e-8, atol=1e-20)


def test_combined_imu_factor_blocks_equal_gtsam() -> None:
    w, values, pre = _setup(3)
    values.update(B(1), gtsam.imuBias.ConstantBias(w.bias_acc[1], w.bias_gyro[1]))
    f = gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), make_pim(w, 0, True))
    Jg, eg = _unwhitened(f, values)
    Jt, et, _ = _torch_blocks(w, pre, combined=True)
    np.testing.assert_allclose(et, eg, atol=1e-12)
    np.testing.assert_allclose(Jt, Jg, atol=1e-10)


def test_analytic_imu_jacobian_equals_autograd() -> None:
    w, _, pre = _setup(4)
    g = w.imu.noise.gravity_vector
    args = [T(a[:1]) for a in (w.R_wb, w.t_wb, w.v_w)] + [T(a[1:2]) for a in
                                                         (w.R_wb, w.t_wb, w.v_w)]
    ba, bg = T(w.bias_acc[:1]), T(w.bias_gyro[:1])
    _, J = _imu_error_and_jacobian(*args, ba, bg, pre, g)

    def f(x: torch.Tensor) -> torch.Tensor:
        Ri, ti = se3.retract(args[0], args[1], x[None, 0:6])
        Rj, tj = se3.retract(args[3], args[4], x[None, 9:15])
        return imu_residual(Ri, ti, args[2] + x[6:9], Rj, tj, args[5] + x[15:18], pre,
                            ba + x[18:21], bg + x[21:24], g)[0]

    Ja = torch.autograd.functional.jacobian(f, torch.zeros(24, dtype=torch.float64))
    np.testing.assert_allclose(J[0].numpy(), Ja.numpy(), atol=1e-10)


def test_bias_and_pose_priors_equal_gtsam() -> None:
    w, values, _ = _setup(5)
    f = bias_prior_factor(B(0), w.bias_pred_acc[0], w.bias_pred_gyro[0], 0.02, 0.002)
    A, b = f.linearize(values).jacobian()
    term = bias_prior_terms(T(w.bias_acc[:1]), T(w.bias_gyro[:1]), T(w.bias_pred_acc[:1]),
                            T(w.bias_pred_gyro[:1]), 0.02, 0.002)
    L = np.linalg.cholesky(term.info[0].numpy()).T
    np.testing.assert_allclose(L @ term.J[0, :, 9:15].numpy(), A, atol=1e-10)
    np.testing.assert_allclose(-L @ term.e[0].numpy(), b, atol=1e-10)
    # Pose prior away from its mean: LogmapDerivative Jacobian.
    mean = gtsam.Pose3.Expmap(np.array([0.1, -0.2, 0.05, 0.3, 0.1, -0.2]))
    sig = np.array([0.01, 0.01, 0.01, 0.05, 0.05, 0.05])
    pf = gtsam.PriorFactorPose3(X(0), mean, gtsam.noiseModel.Diagonal.Sigmas(sig))
    A, b = pf.linearize(values).jacobian()
    R0, t0 = se3.pose_from_gtsam(mean)
    pt = pose_prior_term(T(w.R_wb[0]), T(w.t_wb[0]), T(R0), T(t0), T(sig))
    np.testing.assert_allclose(pt.J[0, :, 0:6].numpy() / sig[:, None], A, atol=1e-9)
    np.testing.assert_allclose(-pt.e[0].numpy() / sig, b, atol=1e-9)
