"""Visual-inertial alignment for the dynamic initialisation (VINS-Mono's LinearAlignment and
RefineGravity, written afresh in the visual frame).

Input: an up-to-scale visual-only reconstruction of N >= 4 frames (body poses in a visual frame
v, computed with the metric extrinsic T_bc but a scale-free map) and the raw IMU between
consecutive frames. Output: gyro bias, metric scale, gravity, velocities and a gravity-aligned
metric trajectory. Steps:

(a) gyro bias by linear least squares on Log(dR^T R_i^T R_j) = Jr(theta) J_R_bg dbg, iterated
    with re-preintegration (acc bias 0 or the given prior);
(b) LinearAlignment: velocities v_k (visual frame, metric), gravity g_v and scale s from
        s (c_j - c_i) - v_i T - g T^2 / 2 = R_i dp + (R_j - R_i) t_bc,
        v_j - v_i - g T = R_i dv,
    with c_k = p_k + R_k t_bc the visual camera centres (the quantities that scale): the metric
    body position is s c_k - R_k t_bc. Position rows are divided by T so that every residual
    is in m/s;
(c) RefineGravity: |g| fixed to the parameters' magnitude, a 2-DoF tangent correction, a few
    iterations, re-solving velocities and scale;
(d) plausibility checks; each refusal returns ``ok=False`` with a readable ``reason``.

World frame: gravity (0, 0, -|g|) and the first body frame's yaw zero (ZYX Euler, as the
static initialiser), the first body frame at the origin. Map points scale with s: a point X_v
of the visual map is ``result.point_to_world(X_v)`` and an inverse depth anchored in a camera
becomes ``inv_depth / s`` (``result.metric_inverse_depth``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.geometry.so3_np import so3_log, so3_right_jacobian
from avio.imu.preintegration import preintegrate_samples
from avio.vio.static_init import rotation_from_up

GYRO_BIAS_ITERATIONS = 3
GYRO_BIAS_TOL = 1e-6  # rad/s, far below any gyro bias instability
GRAVITY_ITERATIONS = 4


@dataclass
class AlignmentResult:
    """Outcome of ``align_visual_inertial``; on a refusal (``ok`` False) the numbers hold what
    was estimated before the refusal (NaN where not reached) and must not be used."""

    ok: bool
    reason: str
    scale: float  # metric length per visual unit (camera-centre terms)
    bias_gyro: np.ndarray  # (3,)
    bias_acc: np.ndarray  # (3,) the prior (zero by default), not estimated
    R_wv: np.ndarray  # (3, 3) visual frame -> gravity-aligned world (first body yaw 0)
    gravity_v: np.ndarray  # (3,) gravity in the visual frame, |g| of the parameters
    residual: float  # m/s, RMS residual of the final least squares
    R_wb: np.ndarray  # (N, 3, 3) world body rotations
    p_wb: np.ndarray  # (N, 3) metric world body positions, first at the origin
    v_w: np.ndarray  # (N, 3) world velocities
    gravity_unconstrained: float = float("nan")  # m/s^2, |g| of the linear alignment (b)
    scale_rel_std: float = float("nan")  # LS standard deviation of s over s
    rotation_residual: float = float("nan")  # rad, RMS gyro-vs-visual rotation after (a)
    offset_v: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # see point_to_world

    def point_to_world(self, X_v: np.ndarray) -> np.ndarray:
        """Points (..., 3) of the visual map to the metric world: R_wv (s X_v - offset_v)."""
        X = np.asarray(X_v, dtype=np.float64)
        return (self.scale * X - self.offset_v) @ self.R_wv.T

    def metric_inverse_depth(self, inv_depth: np.ndarray) -> np.ndarray:
        """Inverse depths (anchored in their cameras) of the visual map, made metric: / s."""
        return np.asarray(inv_depth, dtype=np.float64) / self.scale


def spaced_frames(ids: list[int], t_ns: dict[int, int], spacing_s: float) -> list[int]:
    """The frames of ``ids`` (increasing) at least ``spacing_s`` apart, picked from the newest
    back (the newest is always kept; 5 ms of slack for stamp jitter). 0: all of them."""
    if spacing_s <= 0 or not ids:
        return list(ids)
    out = [ids[-1]]
    for f in reversed(ids[:-1]):
        if (t_ns[out[-1]] - t_ns[f]) * 1e-9 >= spacing_s - 0.005:
            out.append(f)
    return out[::-1]


def _preintegrate(imu: list[ImuSamples], ba: np.ndarray, bg: np.ndarray, params: ImuNoise
                  ) -> tuple[np.ndarray, ...]:
    """(T, dR, dp, dv, right-perturbation Jacobian of dR in bg) of every interval, numpy."""
    B = len(imu)
    pre = preintegrate_samples(
        imu, torch.as_tensor(np.tile(ba, (B, 1))), torch.as_tensor(np.tile(bg, (B, 1))), params)
    theta = pre.theta.numpy()
    J = so3_right_jacobian(theta) @ pre.J_R_bg.numpy()  # d(right perturbation of dR)/d bg
    return pre.dt.numpy(), pre.dR.numpy(), pre.dp.numpy(), pre.dv.numpy(), J


def _solve_gyro_bias(R: np.ndarray, imu: list[ImuSamples], ba: np.ndarray, params: ImuNoise
                     ) -> tuple[np.ndarray, float, tuple[np.ndarray, ...]]:
    """Gyro bias from the visual relative rotations: (bias, RMS rotation angle residual, the
    preintegration at that bias). Gauss-Newton, re-preintegrating at each new bias; stops once
    the step is below GYRO_BIAS_TOL (usually after one step: the model is nearly linear)."""
    bg = np.zeros(3)
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]  # R_i^T R_j
    pre = _preintegrate(imu, ba, bg, params)
    for _ in range(GYRO_BIAS_ITERATIONS):
        r = so3_log(np.swapaxes(pre[1], -1, -2) @ rel)  # (N-1, 3) ~ J dbg
        step, *_ = np.linalg.lstsq(pre[4].reshape(-1, 3), r.reshape(-1), rcond=None)
        if not np.all(np.isfinite(step)) or np.linalg.norm(step) < GYRO_BIAS_TOL:
            break
        bg = bg + step
        pre = _preintegrate(imu, ba, bg, params)
    r = so3_log(np.swapaxes(pre[1], -1, -2) @ rel)
    return bg, float(np.sqrt(np.mean(np.sum(r * r, -1)))), pre


def _alignment_system(
    c: np.ndarray, R: np.ndarray, t_bc: np.ndarray, T: np.ndarray, dp: np.ndarray,
    dv: np.ndarray, g0: np.ndarray | None = None, basis: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) over x = [v_0..v_{N-1}, g (3) or its tangent step (2), s], rows in m/s.

    With ``g0`` and ``basis`` (3, 2) the gravity is g0 + basis @ w and w is solved for (c).
    """
    N = c.shape[0]
    ng = 3 if g0 is None else 2
    n = 3 * N + ng + 1
    A = np.zeros((6 * (N - 1), n))
    b = np.zeros(6 * (N - 1))
    G = np.eye(3) if g0 is None else basis
    for i in range(N - 1):
        Ti = T[i]
        rp, rv = slice(6 * i, 6 * i + 3), slice(6 * i + 3, 6 * i + 6)
        vi, vj = slice(3 * i, 3 * i + 3), slice(3 * i + 3, 3 * i + 6)
        # position: (s dc - v_i T - g T^2/2) / T = (R_i dp + (R_j - R_i) t_bc) / T
        A[rp, vi] = -np.eye(3)
        A[rp, 3 * N:3 * N + ng] = -0.5 * Ti * G
        A[rp, -1] = (c[i + 1] - c[i]) / Ti
        b[rp] = (R[i] @ dp[i] + (R[i + 1] - R[i]) @ t_bc) / Ti
        # velocity: v_j - v_i - g T = R_i dv
        A[rv, vi] = -np.eye(3)
        A[rv, vj] = np.eye(3)
        A[rv, 3 * N:3 * N + ng] = -Ti * G
        b[rv] = R[i] @ dv[i]
        if g0 is not None:
            b[rp] += 0.5 * Ti * g0
            b[rv] += Ti * g0
    return A, b


def _lstsq(A: np.ndarray, b: np.ndarray, residual_floor: float
           ) -> tuple[np.ndarray, float, float]:
    """Column-equilibrated least squares: (x, RMS residual, relative std of the last unknown).

    The noise level behind the std is the residual's, floored at ``residual_floor`` (m/s).
    """
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0] = 1.0
    An = A / norms
    y, *_ = np.linalg.lstsq(An, b, rcond=None)
    x = y / norms
    r = A @ x - b
    rms = float(np.sqrt(np.mean(r * r)))
    dof = max(A.shape[0] - A.shape[1], 1)
    sigma2 = max(float(r @ r) / dof, residual_floor**2)
    s_sv = np.linalg.svd(An, compute_uv=False)
    if s_sv[-1] <= 1e-12 * s_sv[0]:
        return x, rms, float("inf")
    cov = np.linalg.inv(An.T @ An) * sigma2
    std_s = float(np.sqrt(cov[-1, -1])) / norms[-1]
    return x, rms, std_s / abs(x[-1]) if x[-1] != 0 else float("inf")


def _tangent_basis(g: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane perpendicular to g."""
    u = g / np.linalg.norm(g)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(u, b1)], 1)


def _check_inputs(t_ns: np.ndarray, R: np.ndarray, p: np.ndarray, T_bc: np.ndarray,
                  imu: list[ImuSamples], ba: np.ndarray) -> None:
    N = t_ns.shape[0]
    if t_ns.ndim != 1 or N < 4:
        raise ConfigError(f"visual-inertial alignment needs N >= 4 frames, got t_ns {t_ns.shape}")
    if np.any(np.diff(t_ns) <= 0):
        raise ConfigError("frame times must be strictly increasing")
    if R.shape != (N, 3, 3) or p.shape != (N, 3):
        raise ConfigError(f"R_wb_vis must be ({N}, 3, 3) and p_wb_vis ({N}, 3), got "
                          f"{R.shape}, {p.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(p))):
        raise ConfigError("visual poses must be finite")
    if not np.allclose(np.swapaxes(R, -1, -2) @ R, np.eye(3), atol=1e-6):
        raise ConfigError("R_wb_vis holds a matrix that is not a rotation")
    if T_bc.shape != (4, 4) or not np.all(np.isfinite(T_bc)):
        raise ConfigError(f"T_bc must be a finite (4, 4) matrix, got {T_bc.shape}")
    if ba.shape != (3,) or not np.all(np.isfinite(ba)):
        raise ConfigError(f"bias_acc must be a finite (3,) vector, got {ba.shape}")
    if len(imu) != N - 1:
        raise ConfigError(f"need N - 1 = {N - 1} IMU intervals, got {len(imu)}")
    for i, s in enumerate(imu):
        if not isinstance(s, ImuSamples) or len(s) < 2:
            raise ConfigError(f"IMU interval {i} needs at least 2 samples (cut by imu_between)")
        if int(s.t_ns[0]) != int(t_ns[i]) or int(s.t_ns[-1]) != int(t_ns[i + 1]):
            raise ConfigError(
                f"IMU interval {i} spans [{int(s.t_ns[0])}, {int(s.t_ns[-1])}] ns, not the "
                f"frame times [{int(t_ns[i])}, {int(t_ns[i + 1])}] (cut it with imu_between)")


def align_visual_inertial(
    t_ns: np.ndarray,
    R_wb_vis: np.ndarray,
    p_wb_vis: np.ndarray,
    T_bc: np.ndarray,
    imu: list[ImuSamples],
    params: ImuNoise,
    bias_acc: np.ndarray | None = None,
    min_scale: float = 1e-3,
    max_gravity_error: float = 0.1,
    max_residual: float = 0.1,
    max_scale_rel_std: float = 0.05,
    residual_floor: float = 0.01,
    max_rotation_residual: float = np.radians(1.0),
) -> AlignmentResult:
    """Align an up-to-scale visual trajectory with the IMU (see the module doc).

    Refuses (``ok=False``, a reason) when the scale is not finite or below ``min_scale``, the
    unconstrained gravity is more than ``max_gravity_error`` (relative) off |g|, the final RMS
    residual exceeds ``max_residual`` (m/s), or the scale is unobservable: its least-squares
    std (noise: the residual, floored at ``residual_floor`` m/s) exceeds ``max_scale_rel_std``,
    or the visual relative rotations disagree with the gyro (RMS angle residual after the bias
    fit above ``max_rotation_residual`` rad: a wrong extrinsic rotation or time offset).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    R = np.asarray(R_wb_vis, dtype=np.float64)
    p = np.asarray(p_wb_vis, dtype=np.float64)
    T_bc = np.asarray(T_bc, dtype=np.float64)
    ba = np.zeros(3) if bias_acc is None else np.asarray(bias_acc, dtype=np.float64)
    imu = list(imu)
    _check_inputs(t, R, p, T_bc, imu, ba)
    for name, value in (("min_scale", min_scale), ("max_gravity_error", max_gravity_error),
                        ("max_residual", max_residual), ("max_scale_rel_std", max_scale_rel_std),
                        ("residual_floor", residual_floor),
                        ("max_rotation_residual", max_rotation_residual)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be positive and finite, got {value}")
    g_mag = params.gravity
    N = t.shape[0]
    nan3 = np.full(3, np.nan)

    def refuse(reason: str, **partial: object) -> AlignmentResult:
        fields: dict = dict(scale=float("nan"), bias_gyro=nan3, bias_acc=ba, R_wv=np.full(
            (3, 3), np.nan), gravity_v=nan3, residual=float("nan"),
            R_wb=np.full((N, 3, 3), np.nan), p_wb=np.full((N, 3), np.nan),
            v_w=np.full((N, 3), np.nan))
        fields.update(partial)
        return AlignmentResult(ok=False, reason=reason, **fields)

    # (a) gyro bias, then the preintegration at it.
    bg, rot_rms, (T, _, dp, dv, _) = _solve_gyro_bias(R, imu, ba, params)
    if not (np.all(np.isfinite(bg)) and rot_rms <= max_rotation_residual):
        return refuse(f"visual rotations disagree with the gyro: RMS residual "
                      f"{np.degrees(rot_rms):.2f} deg after the bias fit (max "
                      f"{np.degrees(max_rotation_residual):.2f} deg)", bias_gyro=bg,
                      rotation_residual=rot_rms)

    # (b) linear alignment: velocities, gravity, scale.
    t_bc = T_bc[:3, 3]
    c = p + R @ t_bc  # visual camera centres
    A, b = _alignment_system(c, R, t_bc, T, dp, dv)
    x, rms, rel0 = _lstsq(A, b, residual_floor)
    s0, g_v = float(x[-1]), x[3 * N:3 * N + 3]
    g_norm = float(np.linalg.norm(g_v))
    partial: dict = dict(bias_gyro=bg, scale=s0, residual=rms, gravity_unconstrained=g_norm,
                         rotation_residual=rot_rms, scale_rel_std=rel0)
    if not (np.isfinite(s0) and np.isfinite(g_norm)):
        return refuse("the linear alignment gave a non-finite scale or gravity", **partial)
    if s0 < min_scale:
        return refuse(f"linear alignment scale {s0:.4g} is below the minimum {min_scale:g} "
                      "(no translation, or the visual scale has the wrong sign)", **partial)
    if abs(g_norm - g_mag) > max_gravity_error * g_mag:
        return refuse(f"linear alignment gravity |g| = {g_norm:.3f} m/s^2 is more than "
                      f"{100 * max_gravity_error:.0f} % off {g_mag:.3f}", **partial)

    # (c) gravity refined on its sphere.
    g_v = g_v / g_norm * g_mag
    for _ in range(GRAVITY_ITERATIONS):
        Bt = _tangent_basis(g_v)
        A, b = _alignment_system(c, R, t_bc, T, dp, dv, g0=g_v, basis=Bt)
        x, rms, rel_std = _lstsq(A, b, residual_floor)
        g_v = g_v + Bt @ x[3 * N:3 * N + 2]
        g_v = g_v / np.linalg.norm(g_v) * g_mag
    # Velocities and scale at the final gravity (its tangent step ~ 0 after the iterations).
    Bt = _tangent_basis(g_v)
    A, b = _alignment_system(c, R, t_bc, T, dp, dv, g0=g_v, basis=Bt)
    x, rms, rel_std = _lstsq(A, b, residual_floor)
    s = float(x[-1])
    v_v = x[:3 * N].reshape(N, 3)
    partial.update(scale=s, residual=rms, gravity_v=g_v, scale_rel_std=rel_std)

    # (d) plausibility.
    if not np.isfinite(s) or s < min_scale:
        return refuse(f"refined scale {s:.4g} is not above the minimum {min_scale:g}", **partial)
    if not rel_std <= max_scale_rel_std:
        return refuse(f"scale not observable: its std is {100 * rel_std:.1f} % of it (max "
                      f"{100 * max_scale_rel_std:.0f} %); too little translation", **partial)
    if not rms <= max_residual:
        return refuse(f"alignment residual {rms:.3g} m/s exceeds {max_residual:g} m/s "
                      f"(visual and inertial motion disagree)", **partial)

    # Gravity-aligned world: R_wv g_v = (0, 0, -|g|), the first body frame's yaw zero.
    R_wb0 = rotation_from_up(R[0].T @ (-g_v))
    R_wv = R_wb0 @ R[0].T
    pos_v = s * c - R @ t_bc  # metric body positions, visual orientation
    offset_v = pos_v[0]
    return AlignmentResult(
        ok=True, reason=f"aligned (rotation residual {np.degrees(rot_rms):.2g} deg)", scale=s,
        bias_gyro=bg, bias_acc=ba, R_wv=R_wv, gravity_v=g_v, residual=rms,
        R_wb=R_wv @ R, p_wb=(pos_v - offset_v) @ R_wv.T, v_w=v_v @ R_wv.T,
        gravity_unconstrained=g_norm, scale_rel_std=rel_std, rotation_residual=rot_rms,
        offset_v=offset_v,
    )
