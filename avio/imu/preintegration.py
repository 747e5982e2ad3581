"""Batched, differentiable IMU preintegration (paper Eq. 1-3) that reproduces GTSAM's numbers.

Two schemes, both first-order in the bias (Forster et al.) with covariance propagated from the
continuous-time noise densities:

* ``"tangent"`` (default) is GTSAM's ``TangentPreintegration``, which the gtsam 4.3 wheel's
  ``PreintegratedImuMeasurements`` uses: the rotation is kept as a tangent vector ``theta``
  integrated with the inverse right Jacobian, ``theta += Jr(theta)^-1 omega dt``. Its state,
  covariance (``preintMeasCov``, coordinates [theta, p, v]) and bias Jacobians
  (``preintegrated_H_biasAcc/Omega``) match GTSAM to rounding.
* ``"product"`` is the product form of the paper's Eq. 3, ``dR = dR Exp(omega dt)``, with
  Forster's covariance in [right rotation perturbation, p, v] and his bias Jacobians.

Over 40 real EuRoC samples the two rotations differ by about 1e-6 rad. The sample at the start
of each step is held over it (zero-order hold), exactly as GTSAM's
``integrateMeasurement(acc_k, gyro_k, t_{k+1} - t_k)``. Everything is batched over a leading
dimension B of intervals, with a padding mask over the N samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from avio.data.types import ImuSamples
from avio.geometry import so3
from avio.imu.params import ImuParams

SCHEMES = ("tangent", "product")
_SMALL_D = 1e-2  # below this angle the derivative coefficients of Jr use Taylor series


@dataclass
class Preintegration:
    """Preintegrated measurements of B intervals (torch tensors, batched over the first dim).

    ``cov`` is GTSAM's ``preintMeasCov`` (order [rot, pos, vel]); its rotation coordinates are
    ``theta`` for the tangent scheme and a right perturbation of ``dR`` for the product scheme.
    The Jacobians are d(theta or rotation, p, v)/d(bias) at ``bias_acc``/``bias_gyro``, the
    bias the samples were integrated with (the network's predicted bias).
    """

    dt: torch.Tensor  # (B,) total time
    dR: torch.Tensor  # (B, 3, 3)
    dp: torch.Tensor  # (B, 3)
    dv: torch.Tensor  # (B, 3)
    cov: torch.Tensor  # (B, 9, 9)
    J_R_bg: torch.Tensor  # (B, 3, 3)
    J_p_ba: torch.Tensor
    J_p_bg: torch.Tensor
    J_v_ba: torch.Tensor
    J_v_bg: torch.Tensor
    bias_acc: torch.Tensor  # (B, 3)
    bias_gyro: torch.Tensor  # (B, 3)
    theta: torch.Tensor  # (B, 3) tangent rotation (tangent scheme) or Log(dR) (product)
    scheme: str = "tangent"
    # (B, 15, 15) [rot, pos, vel, b_acc, b_gyro] covariance with the bias random walk, GTSAM's
    # PreintegratedCombinedMeasurements.preintMeasCov(); only when preintegrate(combined=True).
    cov_combined: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.dt.shape[0])

    @property
    def vector(self) -> torch.Tensor:
        """(B, 9) [theta, dp, dv], GTSAM's ``pim.preintegrated()`` for the tangent scheme."""
        return torch.cat([self.theta, self.dp, self.dv], -1)

    @property
    def H_bias_acc(self) -> torch.Tensor:
        """(B, 9, 3) GTSAM's ``preintegrated_H_biasAcc`` (rotation rows are zero)."""
        return torch.cat([torch.zeros_like(self.J_p_ba), self.J_p_ba, self.J_v_ba], -2)

    @property
    def H_bias_gyro(self) -> torch.Tensor:
        """(B, 9, 3) GTSAM's ``preintegrated_H_biasOmega``."""
        return torch.cat([self.J_R_bg, self.J_p_bg, self.J_v_bg], -2)

    def corrected(
        self, bias_acc: torch.Tensor, bias_gyro: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(dR, dp, dv) updated to first order to another bias, as GTSAM's biasCorrectedDelta."""
        dba = (bias_acc - self.bias_acc)[..., None]
        dbg = (bias_gyro - self.bias_gyro)[..., None]
        rot = (self.J_R_bg @ dbg)[..., 0]
        if self.scheme == "tangent":
            dR = so3.exp(self.theta + rot)
        else:
            dR = self.dR @ so3.exp(rot)
        dp = self.dp + (self.J_p_ba @ dba + self.J_p_bg @ dbg)[..., 0]
        dv = self.dv + (self.J_v_ba @ dba + self.J_v_bg @ dbg)[..., 0]
        return dR, dp, dv


def _dexp_apply_jacobian(theta: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """d(Jr(theta) c)/d theta for fixed c, (B, 3, 3); exact, Taylor series at small angles."""
    th2 = (theta * theta).sum(-1)
    small = th2 < _SMALL_D * _SMALL_D
    safe2 = torch.where(small, torch.ones_like(th2), th2)
    th = torch.sqrt(safe2)
    # Jr = I - a W + b W^2, a = (1 - cos t) / t^2, b = (t - sin t) / t^3; Da = a'/t, Db = b'/t.
    a_big = (1 - torch.cos(th)) / safe2
    b_big = (th - torch.sin(th)) / (safe2 * th)
    a = torch.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, a_big)
    b = torch.where(small, 1.0 / 6 - th2 / 120 + th2 * th2 / 5040, b_big)
    Da = torch.where(small, -1.0 / 12 + th2 / 180 - th2 * th2 / 6720,
                     (torch.sin(th) / th - 2 * a_big) / safe2)
    Db = torch.where(small, -1.0 / 60 + th2 / 1260 - th2 * th2 / 60480,
                     (a_big - 3 * b_big) / safe2)
    cross = torch.linalg.cross(theta, c)  # theta x c
    dcross = torch.linalg.cross(theta, cross)  # theta x (theta x c)
    eye = torch.eye(3, dtype=theta.dtype, device=theta.device).expand(theta.shape[0], 3, 3)
    tc = (theta * c).sum(-1)[..., None, None]
    outer = lambda x, y: x[..., :, None] * y[..., None, :]  # noqa: E731
    return (
        -Da[..., None, None] * outer(cross, theta)
        + a[..., None, None] * so3.hat(c)
        + b[..., None, None] * (tc * eye + outer(theta, c) - 2 * outer(c, theta))
        + Db[..., None, None] * outer(dcross, theta)
    )


def _blocks(rows: list[list[torch.Tensor]]) -> torch.Tensor:
    return torch.cat([torch.cat(r, -1) for r in rows], -2)


def preintegrate(
    acc: torch.Tensor,
    gyro: torch.Tensor,
    dt: torch.Tensor,
    bias_acc: torch.Tensor,
    bias_gyro: torch.Tensor,
    params: ImuParams,
    mask: torch.Tensor | None = None,
    scheme: str = "tangent",
    combined: bool = False,
) -> Preintegration:
    """Preintegrate B intervals of N samples each (acc, gyro (B,N,3), dt (B,N) s, mask (B,N)).

    Sample k is held over ``dt[:, k]``; steps where ``mask`` is False are skipped (padding).
    Differentiable with respect to the measurements, the step lengths and the biases (B, 3).
    ``combined`` also propagates the 15x15 covariance with the bias random walk (``cov_combined``,
    as GTSAM's CombinedImuFactor preintegration).
    """
    if scheme not in SCHEMES:
        raise ValueError(f"unknown preintegration scheme {scheme!r}, expected one of {SCHEMES}")
    if acc.ndim != 3 or acc.shape[-1] != 3 or gyro.shape != acc.shape:
        raise ValueError(f"acc and gyro must both be (B, N, 3), got {tuple(acc.shape)}, "
                         f"{tuple(gyro.shape)}")
    B, N = acc.shape[:2]
    if dt.shape != (B, N):
        raise ValueError(f"dt must be (B, N) = {(B, N)}, got {tuple(dt.shape)}")
    if bias_acc.shape != (B, 3) or bias_gyro.shape != (B, 3):
        raise ValueError(f"biases must be (B, 3), got {tuple(bias_acc.shape)}, "
                         f"{tuple(bias_gyro.shape)}")
    if mask is not None and mask.shape != (B, N):
        raise ValueError(f"mask must be (B, N) = {(B, N)}, got {tuple(mask.shape)}")
    valid_all = torch.ones(B, N, dtype=torch.bool, device=acc.device) if mask is None else mask
    if bool((dt.detach()[valid_all] <= 0).any()):
        raise ValueError("every integrated step needs dt > 0")

    dtype, dev = acc.dtype, acc.device
    eye3 = torch.eye(3, dtype=dtype, device=dev).expand(B, 3, 3)
    z3 = torch.zeros(B, 3, 3, dtype=dtype, device=dev)
    Qa = params.acc_noise_density**2
    Qg = params.gyro_noise_density**2
    Qi = params.integration_sigma**2

    theta = torch.zeros(B, 3, dtype=dtype, device=dev)
    R = eye3.clone()  # product scheme's running rotation
    p = torch.zeros(B, 3, dtype=dtype, device=dev)
    v = torch.zeros(B, 3, dtype=dtype, device=dev)
    T = torch.zeros(B, dtype=dtype, device=dev)
    cov = torch.zeros(B, 9, 9, dtype=dtype, device=dev)
    H_ba = torch.zeros(B, 9, 3, dtype=dtype, device=dev)
    H_bg = torch.zeros(B, 9, 3, dtype=dtype, device=dev)
    iCov = torch.zeros(9, 9, dtype=dtype, device=dev)
    iCov[3:6, 3:6] = torch.eye(3, dtype=dtype, device=dev) * Qi
    cov15 = torch.zeros(B, 15, 15, dtype=dtype, device=dev) if combined else None
    if combined:
        rw15 = torch.zeros(15, 15, dtype=dtype, device=dev)
        rw15[:9, :9] = iCov
        rw15[9:12, 9:12] = torch.eye(3, dtype=dtype, device=dev) * params.acc_random_walk**2
        rw15[12:15, 12:15] = torch.eye(3, dtype=dtype, device=dev) * params.gyro_random_walk**2
        low15 = torch.cat([torch.zeros(B, 6, 9, dtype=dtype, device=dev),
                           torch.eye(6, dtype=dtype, device=dev).expand(B, 6, 6)], -1)

    full = valid_all.all(0).tolist()  # steps without padding skip the masking
    for k in range(N):
        valid = valid_all[:, k]
        h = dt[:, k] if full[k] else torch.where(valid, dt[:, k], torch.ones_like(dt[:, k]))
        hc = h[:, None, None]
        a = acc[:, k] - bias_acc
        w = gyro[:, k] - bias_gyro
        if scheme == "tangent":
            Rk = so3.exp(theta)
            Jr = so3.right_jacobian(theta)
            Jr_inv = so3.right_jacobian_inv(theta)
            w_t = (Jr_inv @ w[..., None])[..., 0]
            w_t_H_theta = -Jr_inv @ _dexp_apply_jacobian(theta, w_t)
            a_nav_H_theta = Rk @ so3.hat(-a) @ Jr
            A_rr = eye3 + w_t_H_theta * hc
            C_r = Jr_inv * hc
            new_theta = theta + w_t * h[:, None]
            new_R = R
        else:
            Rk = R
            step = so3.exp(w * h[:, None])
            a_nav_H_theta = Rk @ so3.hat(-a)
            A_rr = step.transpose(-1, -2)
            C_r = so3.right_jacobian(w * h[:, None]) * hc
            new_theta = theta
            new_R = R @ step
        a_nav = (Rk @ a[..., None])[..., 0]
        h22 = 0.5 * h * h
        new_p = p + v * h[:, None] + a_nav * h22[:, None]
        new_v = v + a_nav * h[:, None]
        A = _blocks([
            [A_rr, z3, z3],
            [a_nav_H_theta * h22[:, None, None], eye3, eye3 * hc],
            [a_nav_H_theta * hc, z3, eye3],
        ])
        Bm = torch.cat([z3, Rk * h22[:, None, None], Rk * hc], -2)
        Cm = torch.cat([C_r, z3, z3], -2)
        new_cov = (
            A @ cov @ A.transpose(-1, -2)
            + (Qa / hc) * (Bm @ Bm.transpose(-1, -2))
            + (Qg / hc) * (Cm @ Cm.transpose(-1, -2))
            + iCov * hc
        )
        if combined:
            F = torch.cat([torch.cat([A, Bm, Cm], -1), low15], -2)
            top = torch.cat([Bm, Cm], -1)  # noise enters the [rot, pos, vel] rows
            Q = torch.zeros(B, 6, 6, dtype=dtype, device=dev)
            Q[:, :3, :3] = torch.eye(3, dtype=dtype, device=dev) * Qa
            Q[:, 3:, 3:] = torch.eye(3, dtype=dtype, device=dev) * Qg
            noise = torch.zeros(B, 15, 15, dtype=dtype, device=dev)
            noise[:, :9, :9] = top @ (Q / hc) @ top.transpose(-1, -2)
            new_cov15 = F @ cov15 @ F.transpose(-1, -2) + noise + rw15 * hc
            cov15 = new_cov15 if full[k] else torch.where(valid[:, None, None], new_cov15, cov15)
        new_H_ba = A @ H_ba - Bm
        new_H_bg = A @ H_bg - Cm

        if full[k]:
            theta, R, p, v, T = new_theta, new_R, new_p, new_v, T + h
            cov, H_ba, H_bg = new_cov, new_H_ba, new_H_bg
            continue
        v1, v2 = valid[:, None], valid[:, None, None]
        theta = torch.where(v1, new_theta, theta)
        R = torch.where(v2, new_R, R)
        p = torch.where(v1, new_p, p)
        v = torch.where(v1, new_v, v)
        T = torch.where(valid, T + h, T)
        cov = torch.where(v2, new_cov, cov)
        H_ba = torch.where(v2, new_H_ba, H_ba)
        H_bg = torch.where(v2, new_H_bg, H_bg)

    if scheme == "tangent":
        dR = so3.exp(theta)
    else:
        dR = R
        theta = so3.log(R)
    return Preintegration(
        dt=T, dR=dR, dp=p, dv=v, cov=cov,
        J_R_bg=H_bg[:, 0:3], J_p_ba=H_ba[:, 3:6], J_p_bg=H_bg[:, 3:6],
        J_v_ba=H_ba[:, 6:9], J_v_bg=H_bg[:, 6:9],
        bias_acc=bias_acc, bias_gyro=bias_gyro, theta=theta, scheme=scheme,
        cov_combined=cov15,
    )


def intervals_from_samples(
    samples: Sequence[ImuSamples], dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pad B intervals into (acc, gyro (B,N,3), dt (B,N) s, mask (B,N)) for ``preintegrate``.

    An interval of n samples (both boundary samples included, as ``imu_between`` cuts them)
    gives n - 1 steps: step k holds sample k over ``t_{k+1} - t_k`` (GTSAM's
    ``integrateMeasurement(acc_k, gyro_k, t_{k+1} - t_k)``); the last sample only closes the
    interval (it starts the next one). A single sample gives an empty (identity) interval.
    """
    if len(samples) == 0:
        raise ValueError("intervals_from_samples needs at least one interval")
    steps = []
    for i, s in enumerate(samples):
        if len(s) < 1:
            raise ValueError(f"interval {i} has no IMU sample")
        d = np.diff(s.t_ns)
        if np.any(d <= 0):
            raise ValueError(f"interval {i}: IMU timestamps not strictly increasing")
        steps.append(len(s) - 1)
    B, N = len(samples), max(max(steps), 1)
    acc = np.zeros((B, N, 3))
    gyro = np.zeros((B, N, 3))
    dt = np.ones((B, N))
    mask = np.zeros((B, N), dtype=bool)
    for i, (s, n) in enumerate(zip(samples, steps, strict=True)):
        acc[i, :n] = s.acc[:n]
        gyro[i, :n] = s.gyro[:n]
        dt[i, :n] = np.diff(s.t_ns).astype(np.float64) * 1e-9
        mask[i, :n] = True
    return (torch.as_tensor(acc, dtype=dtype), torch.as_tensor(gyro, dtype=dtype),
            torch.as_tensor(dt, dtype=dtype), torch.as_tensor(mask))


def merge_samples(first: ImuSamples, second: ImuSamples) -> ImuSamples:
    """Raw samples of two consecutive intervals as one (their shared boundary sample once).

    Used when a keyframe between them is removed: the merged interval is re-preintegrated from
    these samples rather than composed from the two preintegrations.
    """
    if len(first) == 0 or len(second) == 0:
        raise ValueError("cannot merge an empty IMU interval")
    if int(first.t_ns[-1]) != int(second.t_ns[0]):
        raise ValueError(
            f"intervals are not consecutive: first ends at {int(first.t_ns[-1])} ns, "
            f"second starts at {int(second.t_ns[0])} ns"
        )
    return ImuSamples(
        np.concatenate([first.t_ns, second.t_ns[1:]]),
        np.concatenate([first.gyro, second.gyro[1:]]),
        np.concatenate([first.acc, second.acc[1:]]),
    )


def preintegrate_samples(
    samples: Sequence[ImuSamples],
    bias_acc: torch.Tensor,
    bias_gyro: torch.Tensor,
    params: ImuParams,
    scheme: str = "tangent",
) -> Preintegration:
    """``preintegrate`` over a list of intervals cut by ``imu_between`` (biases (B, 3))."""
    acc, gyro, dt, mask = intervals_from_samples(samples, dtype=bias_acc.dtype)
    return preintegrate(acc, gyro, dt, bias_acc, bias_gyro, params, mask=mask, scheme=scheme)
