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

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ArgumentError
from avio.geometry import so3

SCHEMES = ("tangent", "product")
_SMALL_D = 1e-2  # below this angle the derivative coefficients of Jr use Taylor series
_SMALL_JR = 1e-4  # so3's Taylor threshold of Jr^-1 (the same numbers as so3.right_jacobian_inv)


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


def _jr_inv_apply(theta: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Jr(theta)^-1 w = w + theta x w / 2 + c(theta) theta x (theta x w), batched (B, 3).

    The same coefficient (Taylor series below 1e-4 rad) as ``so3.right_jacobian_inv``, as a
    matrix-free product: the one recursive operation of the tangent scheme stays cheap.
    """
    th2 = (theta * theta).sum(-1)
    small = th2 < _SMALL_JR * _SMALL_JR
    safe2 = torch.where(small, torch.ones_like(th2), th2)
    th = torch.sqrt(safe2)
    c = torch.where(small, 1.0 / 12 + th2 / 720 + th2 * th2 / 30240,
                    1 / safe2 - (1 + torch.cos(th)) / (2 * th * torch.sin(th)))
    cr = torch.linalg.cross(theta, w)
    return w + 0.5 * cr + c[..., None] * torch.linalg.cross(theta, cr)


def _suffix_products(A: torch.Tensor) -> torch.Tensor:
    """Phi[:, k] = A[:, N-1] @ ... @ A[:, k+1] (identity for k = N-1), for A (B, N, n, n).

    A log-depth (Hillis-Steele) scan: ceil(log2 N) batched matmuls instead of N sequential ones.
    """
    B, N, n = A.shape[0], A.shape[1], A.shape[-1]
    eye = torch.eye(n, dtype=A.dtype, device=A.device).expand(B, 1, n, n)
    P = torch.cat([A[:, 1:], eye], 1)  # P[:, k] = A[:, k+1] (product over an empty range at N-1)
    s = 1
    while s < N - 1:
        # P[:, k] covers A[k+1 .. k+s]; extend it with the next s factors P[:, k+s].
        P = torch.cat([P[:, s:] @ P[:, :-s], P[:, -s:]], 1)
        s *= 2
    return P


def _prefix_products(M: torch.Tensor) -> torch.Tensor:
    """C[:, k] = M[:, 0] @ ... @ M[:, k] for M (B, N, n, n), by the same log-depth scan."""
    N = M.shape[1]
    C = M
    s = 1
    while s < N:
        C = torch.cat([C[:, :s], C[:, :-s] @ C[:, s:]], 1)
        s *= 2
    return C


def _tangent_rotation(theta0: torch.Tensor, w: torch.Tensor, h: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The recursion theta += Jr(theta)^-1 w h: (theta before each step (B,N,3), the rotated
    rates Jr^-1 w (B,N,3), the final theta (B,3)). Only this part is sequential."""
    theta = theta0
    thetas, rates = [], []
    for k in range(w.shape[1]):
        w_t = _jr_inv_apply(theta, w[:, k])
        thetas.append(theta)
        rates.append(w_t)
        theta = theta + w_t * h[:, k, None]
    return torch.stack(thetas, 1), torch.stack(rates, 1), theta


def preintegrate(
    acc: torch.Tensor,
    gyro: torch.Tensor,
    dt: torch.Tensor,
    bias_acc: torch.Tensor,
    bias_gyro: torch.Tensor,
    params: ImuNoise,
    mask: torch.Tensor | None = None,
    scheme: str = "tangent",
    combined: bool = False,
) -> Preintegration:
    """Preintegrate B intervals of N samples each (acc, gyro (B,N,3), dt (B,N) s, mask (B,N)).

    Sample k is held over ``dt[:, k]``; steps where ``mask`` is False are skipped (padding).
    Differentiable with respect to the measurements, the step lengths and the biases (B, 3).
    ``combined`` also propagates the 15x15 covariance with the bias random walk (``cov_combined``,
    as GTSAM's CombinedImuFactor preintegration).

    Vectorised over the samples: only the tangent scheme's rotation recursion is a loop; every
    per-step matrix (transition A_k, noise Q_k, bias input G_k) is built for all steps at once,
    and the linear recursions cov <- A cov A^T + Q, H <- A H - G are summed in closed form,
    cov = sum_k Phi_k Q_k Phi_k^T with Phi_k = A_{N-1} ... A_{k+1} from a log-depth scan.
    A padded step is the identity (A = I, Q = 0, G = 0).
    """
    if scheme not in SCHEMES:
        raise ArgumentError(f"unknown preintegration scheme {scheme!r}, expected one of {SCHEMES}")
    if acc.ndim != 3 or acc.shape[-1] != 3 or gyro.shape != acc.shape:
        raise ArgumentError(f"acc and gyro must both be (B, N, 3), got {tuple(acc.shape)}, "
                         f"{tuple(gyro.shape)}")
    B, N = acc.shape[:2]
    if dt.shape != (B, N):
        raise ArgumentError(f"dt must be (B, N) = {(B, N)}, got {tuple(dt.shape)}")
    if bias_acc.shape != (B, 3) or bias_gyro.shape != (B, 3):
        raise ArgumentError(f"biases must be (B, 3), got {tuple(bias_acc.shape)}, "
                         f"{tuple(bias_gyro.shape)}")
    if mask is not None and mask.shape != (B, N):
        raise ArgumentError(f"mask must be (B, N) = {(B, N)}, got {tuple(mask.shape)}")
    valid = torch.ones(B, N, dtype=torch.bool, device=acc.device) if mask is None else mask
    if bool((dt.detach()[valid] <= 0).any()):
        raise ArgumentError("every integrated step needs dt > 0")

    dtype, dev = acc.dtype, acc.device
    Qa = params.acc_noise_density**2
    Qg = params.gyro_noise_density**2
    Qi = params.integration_sigma**2
    # Padded steps get h = 0 (an identity step) and a safe 1 where h divides.
    h = dt if mask is None else torch.where(valid, dt, torch.zeros_like(dt))
    hs = dt if mask is None else torch.where(valid, dt, torch.ones_like(dt))
    a = acc - bias_acc[:, None]
    w = gyro - bias_gyro[:, None]
    hc, h22 = h[..., None, None], (0.5 * h * h)[..., None, None]
    eye3 = torch.eye(3, dtype=dtype, device=dev).expand(B, N, 3, 3)
    z3 = torch.zeros(B, N, 3, 3, dtype=dtype, device=dev)
    flat = lambda x: x.reshape(B * N, *x.shape[2:])  # noqa: E731
    unflat = lambda x: x.reshape(B, N, *x.shape[1:])  # noqa: E731

    if scheme == "tangent":
        thetas, w_t, theta = _tangent_rotation(
            torch.zeros(B, 3, dtype=dtype, device=dev), w, h)
        th = flat(thetas)
        Rk = unflat(so3.exp(th))
        Jr = unflat(so3.right_jacobian(th))
        Jr_inv = unflat(so3.right_jacobian_inv(th))
        w_t_H_theta = -Jr_inv @ unflat(_dexp_apply_jacobian(th, flat(w_t)))
        a_nav_H_theta = Rk @ so3.hat(-a) @ Jr
        A_rr = eye3 + w_t_H_theta * hc
        C_r = Jr_inv * hc
    else:
        wh = flat(w * h[..., None])
        step = unflat(so3.exp(wh))
        C = _prefix_products(step)  # rotation after each step
        R_end = C[:, -1]
        Rk = torch.cat([eye3[:, :1], C[:, :-1]], 1)  # rotation at the start of each step
        a_nav_H_theta = Rk @ so3.hat(-a)
        A_rr = step.transpose(-1, -2)
        C_r = unflat(so3.right_jacobian(wh)) * hc

    # Position and velocity: sums of the rotated accelerations (no recursion left).
    a_nav = (Rk @ a[..., None])[..., 0]
    dv_k = a_nav * h[..., None]
    v_incl = torch.cumsum(dv_k, 1)
    v_before = v_incl - dv_k
    v = v_incl[:, -1]
    p = (v_before * h[..., None] + a_nav * h22[..., 0]).sum(1)
    T = h.sum(1)

    A = _blocks([
        [A_rr, z3, z3],
        [a_nav_H_theta * h22, eye3, eye3 * hc],
        [a_nav_H_theta * hc, z3, eye3],
    ])
    Bm = torch.cat([z3, Rk * h22, Rk * hc], -2)
    Cm = torch.cat([C_r, z3, z3], -2)
    iCov = torch.zeros(9, 9, dtype=dtype, device=dev)
    iCov[3:6, 3:6] = torch.eye(3, dtype=dtype, device=dev) * Qi
    hq = hs[..., None, None]
    Q = ((Qa / hq) * (Bm @ Bm.transpose(-1, -2)) + (Qg / hq) * (Cm @ Cm.transpose(-1, -2))
         + iCov * hc)
    Phi = _suffix_products(A)
    cov = (Phi @ Q @ Phi.transpose(-1, -2)).sum(1)
    H = -(Phi @ torch.cat([Bm, Cm], -1)).sum(1)  # [d/d b_acc | d/d b_gyro] (B, 9, 6)
    H_ba, H_bg = H[..., :3], H[..., 3:]

    cov15 = None
    if combined:
        low = torch.cat([torch.zeros(B, N, 6, 9, dtype=dtype, device=dev),
                         torch.eye(6, dtype=dtype, device=dev).expand(B, N, 6, 6)], -1)
        F = torch.cat([torch.cat([A, Bm, Cm], -1), low], -2)
        rw = torch.zeros(6, 6, dtype=dtype, device=dev)
        rw[:3, :3] = torch.eye(3, dtype=dtype, device=dev) * params.acc_random_walk**2
        rw[3:, 3:] = torch.eye(3, dtype=dtype, device=dev) * params.gyro_random_walk**2
        zq = torch.zeros(B, N, 9, 6, dtype=dtype, device=dev)
        Q15 = torch.cat([torch.cat([Q, zq], -1),
                         torch.cat([zq.transpose(-1, -2), rw * hc], -1)], -2)
        Phi15 = _suffix_products(F)
        cov15 = (Phi15 @ Q15 @ Phi15.transpose(-1, -2)).sum(1)

    if scheme == "tangent":
        dR = so3.exp(theta)
    else:
        dR = R_end
        theta = so3.log(R_end)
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
        raise ArgumentError("intervals_from_samples needs at least one interval")
    steps = []
    for i, s in enumerate(samples):
        if len(s) < 1:
            raise ArgumentError(f"interval {i} has no IMU sample")
        d = np.diff(s.t_ns)
        if np.any(d <= 0):
            raise ArgumentError(f"interval {i}: IMU timestamps not strictly increasing")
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
        raise ArgumentError("cannot merge an empty IMU interval")
    if int(first.t_ns[-1]) != int(second.t_ns[0]):
        raise ArgumentError(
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
    params: ImuNoise,
    scheme: str = "tangent",
) -> Preintegration:
    """``preintegrate`` over a list of intervals cut by ``imu_between`` (biases (B, 3))."""
    acc, gyro, dt, mask = intervals_from_samples(samples, dtype=bias_acc.dtype)
    return preintegrate(acc, gyro, dt, bias_acc, bias_gyro, params, mask=mask, scheme=scheme)
