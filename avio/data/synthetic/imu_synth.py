"""IMU measurements from a trajectory: exact rates and specific force, plus sensor noise.

Two samplings of the truth: ``instant`` (default) gives the analytic body rate and specific
force at each sample time, as an ideal sensor would; ``interval`` gives the constant rate and
specific force that carry the exact state at ``t_k`` to the exact state at ``t_k+1`` under
the zero-order-hold integration of GTSAM's preintegration (rotation and velocity exact,
position to the trapezoid rule), for tests that need sub-millimetre agreement.

Discrete-time noise model at rate f: ``meas = true + bias + n`` with white noise
``n ~ N(0, (density * sqrt(f))^2)`` and a bias random walk ``b[k+1] = b[k] + N(0, (rw/sqrt(f))^2)``,
the same model GTSAM's and Kalibr's noise parameters assume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from avio.data.synthetic.trajectory import TrajectoryState
from avio.data.types import ImuNoise
from avio.errors import ConfigError

GRAVITY_W = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class SyntheticImu:
    """Noisy measurements and the biases that were added to them, per sample."""

    gyro: np.ndarray  # (N, 3) rad/s
    acc: np.ndarray  # (N, 3) m/s^2
    bg: np.ndarray  # (N, 3) gyro bias in the measurement
    ba: np.ndarray  # (N, 3) accel bias in the measurement


SAMPLINGS = ("instant", "interval")


def true_imu(states: TrajectoryState) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free body angular rate and specific force ``R_wb^T (a_w - g_w)``."""
    f_w = states.a_w - GRAVITY_W[None]
    f_b = np.einsum("nji,nj->ni", states.R_wb, f_w)
    return states.omega_b.copy(), f_b


def interval_imu(states: TrajectoryState) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold rate and specific force between consecutive states (N-1 samples).

    ``w_k = Log(R_k^T R_k+1) / dt`` and ``f_k = R_k^T ((v_k+1 - v_k) / dt - g_w)``.
    """
    dt = np.diff(states.t)[:, None]
    R = states.R_wb
    dR = np.einsum("nji,njk->nik", R[:-1], R[1:])
    w = Rotation.from_matrix(dR).as_rotvec() / dt
    f_w = np.diff(states.v_w, axis=0) / dt - GRAVITY_W[None]
    return w, np.einsum("nji,nj->ni", R[:-1], f_w)


def synthesize_imu(
    states: TrajectoryState,
    noise: ImuNoise,
    rng: np.random.Generator,
    bg0: np.ndarray,
    ba0: np.ndarray,
    noise_scale: float = 1.0,
    sampling: str = "instant",
) -> SyntheticImu:
    """Measurements at the state times (uniform at ``noise.rate_hz``) with biases and noise.

    With ``sampling="interval"`` the last state only closes the last interval: the result has
    one sample fewer than ``states``.
    """
    if sampling == "instant":
        gyro, acc = true_imu(states)
    elif sampling == "interval":
        gyro, acc = interval_imu(states)
    else:
        raise ConfigError(f"unknown IMU sampling {sampling!r}; choose from {SAMPLINGS}")
    n = gyro.shape[0]
    rate = noise.rate_hz
    # One block of 12 normals per sample, drawn even at noise_scale 0: the stream does not
    # depend on the knobs, and a shorter sequence's noise is a prefix of a longer one's.
    z = rng.standard_normal((n, 4, 3))
    white_g = z[:, 0] * noise.gyro_noise_density * np.sqrt(rate)
    white_a = z[:, 1] * noise.acc_noise_density * np.sqrt(rate)
    step_g = z[:, 2] * noise.gyro_random_walk / np.sqrt(rate)
    step_a = z[:, 3] * noise.acc_random_walk / np.sqrt(rate)
    step_g[0] = step_a[0] = 0.0
    bg = bg0[None] + np.cumsum(step_g * noise_scale, axis=0)
    ba = ba0[None] + np.cumsum(step_a * noise_scale, axis=0)
    return SyntheticImu(
        gyro=gyro + bg + white_g * noise_scale,
        acc=acc + ba + white_a * noise_scale,
        bg=bg,
        ba=ba,
    )
