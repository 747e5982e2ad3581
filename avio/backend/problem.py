"""Solver-independent description of one window solve: mode, damping, iterations, gauge priors.

Both back ends read the same ``SolveConfig`` so that they build the same least-squares problem:
``visual`` (poses and inverse depths, frames < n_fixed held fixed), ``learned`` (paper: ImuFactor
preintegrated at the predicted bias b_hat plus the learned-bias prior) or ``random_walk``
(CombinedImuFactor, the I_RW baseline). Without a marginalisation prior the gauge of the IMU
modes is fixed by priors on the first keyframe (pose, velocity and, in random-walk mode, bias).
"""

from __future__ import annotations

from dataclasses import dataclass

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
    first_rot_sigma: float = 1e-3  # rad
    first_trans_sigma: float = 1e-3  # m
    first_vel_sigma: float = 0.1  # m/s
    first_bias_acc_sigma: float = 0.1  # random-walk mode
    first_bias_gyro_sigma: float = 0.01
    zero_velocity_sigma: float = 0.01  # m/s, prior V(k) = 0 on keyframes flagged standing still

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown solve mode {self.mode!r}, expected one of {MODES}")
        if not self.zero_velocity_sigma > 0:
            raise ConfigError("zero_velocity_sigma must be > 0")
        if self.iters < 0 or self.damping < 0:
            raise ConfigError("iters and damping must be >= 0")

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
