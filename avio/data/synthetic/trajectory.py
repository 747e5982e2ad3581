"""Smooth parametric 6-DoF body trajectories with analytic first and second derivatives.

Position is a centre plus a sum of sinusoids; orientation is
``R_wb = Rz(yaw) Exp(tilt) B`` with ``B`` the hover attitude (EuRoC-like: body x up, camera
forward) and yaw and tilt sums of sinusoids, all evaluated at a warped time whose rate is zero
while hovering and rises with a quintic smoothstep, so the platform rests, then starts. An
optional yaw burst (a fault of the fault matrix) adds a quintic-smoothstep turn in real time.
All derivatives are analytic, so the IMU synthesised from them is exact up to float rounding.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avio.errors import ArgumentError
from avio.geometry.so3_np import so3_exp, so3_right_jacobian

# Hover attitude: body x along world up, body z (EuRoC camera optical axis) along world x.
HOVER_B = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """(N,) -> (N, 3, 3) rotations about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = 1.0
    return R


@dataclass(frozen=True)
class Sinusoids:
    """Sum over k of ``amp[k, d] * sin(2 pi freq[k, d] t + phase[k, d])`` per dimension d."""

    amp: np.ndarray  # (K, D)
    freq_hz: np.ndarray  # (K, D)
    phase: np.ndarray  # (K, D)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second time derivative, each (N, D)."""
        w = 2.0 * np.pi * self.freq_hz
        arg = w[None] * t[:, None, None] + self.phase[None]
        s, c = np.sin(arg), np.cos(arg)
        a = self.amp[None]
        return (a * s).sum(1), (a * w * c).sum(1), -(a * w * w * s).sum(1)

    def scaled_time(self, k: float) -> Sinusoids:
        """The same curves run ``k`` times faster."""
        return Sinusoids(self.amp, self.freq_hz * k, self.phase)


def quintic_smoothstep(u: np.ndarray, span: float, scale: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``scale * s(u)``, ``s(u) = u^3 (10 - 15 u + 6 u^2)``, of ``u`` in [0, 1] (clipped
    already), and its rate in time for ``u = (t - t0) / span``: C2, flat at both ends, peak
    rate ``15/8 scale / span``."""
    inside = (u > 0) & (u < 1)
    rate = np.where(inside, scale * 30 * u * u * (1 - u) ** 2 / span, 0.0)
    return scale * u**3 * (10 - 15 * u + 6 * u * u), rate


def time_warp(t: np.ndarray, hover_s: float, ramp_s: float) -> tuple[np.ndarray, ...]:
    """Warped time tau(t) with rate e = dtau/dt rising from 0 to 1 (quintic smoothstep).

    Returns tau, e, de/dt. Curves evaluated at tau start at rest and speed up smoothly, so the
    platform hovers for ``hover_s`` and reaches full pace after ``ramp_s`` more seconds.
    """
    if ramp_s <= 0:
        on = t >= hover_s
        return np.where(on, t - hover_s, 0.0), on.astype(np.float64), np.zeros_like(t)
    s = np.clip((t - hover_s) / ramp_s, 0.0, 1.0)
    e, de = quintic_smoothstep(s, ramp_s)
    tau = ramp_s * s**4 * (2.5 - 3 * s + s * s) + np.maximum(t - hover_s - ramp_s, 0.0)
    return tau, e, de


def smoothstep_turn(t: np.ndarray, t0: float, seconds: float, angle: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Angle and rate of a turn by ``angle`` over ``[t0, t0 + seconds]`` (quintic smoothstep).

    ``angle * s(u)``, ``u = (t - t0) / seconds``, ``s = u^3 (10 - 15 u + 6 u^2)``: C2, so the
    rate and the angular acceleration are continuous; the peak rate is ``15/8 angle / seconds``.
    """
    return quintic_smoothstep(np.clip((t - t0) / seconds, 0.0, 1.0), seconds, angle)


@dataclass(frozen=True)
class TrajectoryState:
    """Body states at times ``t`` (s): pose, world velocity and acceleration, body rate."""

    t: np.ndarray  # (N,)
    p_wb: np.ndarray  # (N, 3)
    R_wb: np.ndarray  # (N, 3, 3)
    v_w: np.ndarray  # (N, 3)
    a_w: np.ndarray  # (N, 3)
    omega_b: np.ndarray  # (N, 3) angular velocity in the body frame


@dataclass(frozen=True)
class Trajectory:
    """``p = centre + S_p(tau)``, ``R = Rz(yaw0 + S_yaw(tau)) Exp(tilt0 + S_tilt(tau)) B``.

    ``tau`` is the warped time of :func:`time_warp`, so the motion starts from rest. A yaw
    burst (``burst_rad`` over ``burst_s`` seconds from real time ``burst_t0``, see
    :func:`smoothstep_turn`) adds to the yaw; with ``burst_rad == 0`` (the default) it is not
    evaluated at all, so trajectories without one are bit-identical to before it existed.
    """

    centre: np.ndarray  # (3,)
    position: Sinusoids  # D = 3
    yaw0: float
    yaw: Sinusoids  # D = 1
    tilt0: np.ndarray  # (3,)
    tilt: Sinusoids  # D = 3
    hover_s: float
    ramp_s: float
    base: np.ndarray = field(default_factory=HOVER_B.copy)
    burst_t0: float = 0.0  # s, real time (not warped), from the trajectory's start
    burst_s: float = 0.5
    burst_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.burst_rad != 0 and not self.burst_s > 0:
            raise ArgumentError(f"a yaw burst needs a positive duration, got {self.burst_s}")

    def evaluate(self, t: np.ndarray) -> TrajectoryState:
        """States at times ``t`` (seconds from the trajectory start), all analytic."""
        t = np.asarray(t, dtype=np.float64)
        tau, e, de = time_warp(t, self.hover_s, self.ramp_s)
        e, de = e[:, None], de[:, None]
        s, ds, dds = self.position.evaluate(tau)
        p = self.centre[None] + s
        v = ds * e
        a = dds * e * e + ds * de
        y, dy, _ = self.yaw.evaluate(tau)
        yaw = self.yaw0 + y[:, 0]
        dyaw = (dy * e)[:, 0]
        if self.burst_rad != 0:
            turn, rate = smoothstep_turn(t, self.burst_t0, self.burst_s, self.burst_rad)
            yaw, dyaw = yaw + turn, dyaw + rate
        g, dg, _ = self.tilt.evaluate(tau)
        phi = self.tilt0[None] + g
        dphi = dg * e
        E = so3_exp(phi)
        R = rot_z(yaw) @ E @ self.base
        ez = np.array([0.0, 0.0, 1.0])
        w_level = np.einsum("nji,j->ni", E, ez) * dyaw[:, None]  # E^T e_z yaw'
        w_level += np.einsum("nij,nj->ni", so3_right_jacobian(phi), dphi)
        omega_b = w_level @ self.base  # B^T w, row-vector form
        return TrajectoryState(t, p, R, v, a, omega_b)
