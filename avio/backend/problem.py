"""Solver-independent description of one window solve: mode, damping, iterations, gauge priors.

Both back ends read the same ``SolveConfig`` so that they build the same least-squares problem:
``visual`` (poses and inverse depths, frames < n_fixed held fixed), ``learned`` (paper: ImuFactor
preintegrated at the predicted bias b_hat plus the learned-bias prior) or ``random_walk``
(CombinedImuFactor, the I_RW baseline); ``bias_chain`` adds the random walk's between-bias
factor to the learned mode. Without a marginalisation prior the gauge of the IMU
modes is fixed by priors on the first keyframe (pose, velocity and, in random-walk mode, bias).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.backend.window import Window
from avio.errors import ConfigError

MODES = ("visual", "learned", "random_walk")


@dataclass(frozen=True)
class SolveConfig:
    """What to solve and how: GN iterations, fixed additive damping, first-keyframe priors."""

    mode: str = "learned"
    iters: int = 2
    damping: float = 1e-4
    n_fixed: int = 2  # visual mode only: frames held fixed (2 also fixes the monocular scale)
    first_rot_sigma: float = 1e-3  # rad; with first_tilt_sigma: about the world z axis (yaw)
    # roll and pitch of the first keyframe's prior (None: first_rot_sigma on all three axes).
    # Gravity makes them observable in VIO; only yaw and position are free (4-DoF gauge).
    first_tilt_sigma: float | None = None  # rad
    first_trans_sigma: float = 1e-3  # m
    first_vel_sigma: float = 0.1  # m/s
    first_bias_acc_sigma: float = 0.1  # random-walk mode
    first_bias_gyro_sigma: float = 0.01
    zero_velocity_sigma: float = 0.01  # m/s, prior V(k) = 0 on keyframes flagged standing still
    # learned mode: also tie consecutive keyframes' biases, b_{k+1} - b_k ~ N(0, rw^2 dt) with
    # the IMU's random-walk densities (the CombinedImuFactor's bias rows, as a separate factor).
    # Without it each bias is held only by its own interval and its learned prior, and an
    # untrained GRU leaves it poorly observable (docs/online_learning.md, "Bias chain").
    bias_chain: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown solve mode {self.mode!r}, expected one of {MODES}")
        if not self.zero_velocity_sigma > 0:
            raise ConfigError("zero_velocity_sigma must be > 0")
        if self.first_tilt_sigma is not None and not self.first_tilt_sigma > 0:
            raise ConfigError("first_tilt_sigma must be > 0 (or None)")
        if self.iters < 0 or self.damping < 0:
            raise ConfigError("iters and damping must be >= 0")
        if self.bias_chain and self.mode != "learned":
            raise ConfigError("bias_chain applies to the learned mode only (random_walk has "
                              "its own, visual has no biases)")

    @property
    def uses_imu(self) -> bool:
        """Whether velocities and biases are states (IMU modes)."""
        return self.mode != "visual"

    @property
    def block(self) -> int:
        """State dimension per keyframe: 6 (pose) or 15 (pose, velocity, bias)."""
        return 15 if self.uses_imu else 6


def check_window_for(window: Window, config: SolveConfig) -> None:
    """ConfigError when the window cannot be solved in the chosen mode."""
    if config.mode == "visual" and window.prior is not None:
        raise ConfigError("visual mode does not take a marginalisation prior (IMU states)")
    if config.uses_imu and window.n_frames > 1 and not window.imu_mask.any(axis=1).all():
        raise ConfigError("every IMU interval needs at least one sample in the IMU modes")


def first_pose_information(config: SolveConfig, R0: np.ndarray) -> np.ndarray:
    """6x6 information of the first keyframe's pose prior at rotation ``R0`` (GTSAM's Pose3
    tangent order: rotation, then translation, both in the body frame).

    Without ``first_tilt_sigma`` it is diagonal. With it, the rotation block holds the
    rotation about the world z axis (body direction u = R0^T e_z) to ``first_rot_sigma`` and
    the two tilts to ``first_tilt_sigma``: u u^T / s_rot^2 + (I - u u^T) / s_tilt^2.
    """
    info = np.zeros((6, 6))
    if config.first_tilt_sigma is None:
        info[:3, :3] = np.eye(3) / config.first_rot_sigma**2
    else:
        u = np.asarray(R0, dtype=np.float64).T @ np.array([0.0, 0.0, 1.0])
        uu = np.outer(u, u)
        info[:3, :3] = uu / config.first_rot_sigma**2 + (np.eye(3) - uu) / (
            config.first_tilt_sigma**2)
    info[3:, 3:] = np.eye(3) / config.first_trans_sigma**2
    return info


def bias_chain_sigmas(window: Window) -> np.ndarray:
    """(K-1, 6) sigmas of b_{k+1} - b_k per interval: the random-walk densities (acc, gyro)
    times sqrt(interval seconds)."""
    noise = window.imu.noise
    dt = np.where(window.imu_mask, window.imu_dt, 0.0).sum(axis=1)[: window.n_frames - 1]
    dens = np.array([noise.acc_random_walk] * 3 + [noise.gyro_random_walk] * 3)
    return dens[None, :] * np.sqrt(np.maximum(dt, 1e-9))[:, None]
