"""Static initialisation from about one second of IMU at rest (as OpenVINS's static initialiser).

At rest the accelerometer reads the specific force R_wb^T (0, 0, |g|): its mean gives the
gravity direction in the body, hence roll and pitch of R_wb (yaw is unobservable and set to 0);
the mean gyro is the gyro bias; the velocity is zero. The accelerometer bias is left at zero:
in one static orientation a bias component across gravity is indistinguishable from a tilt
(and one along it from a gravity-magnitude error), so it is left to the later optimisation.

Stillness is judged on 50 ms block means (``smooth_s``): a MAV standing with its rotors on
vibrates by about 1 m/s^2 and 0.1 rad/s (raw std on EuRoC), as much as slow flight, but the
vibration averages out in 50 ms while motion does not. The default thresholds come from
1-s windows of the real EuRoC ADIS16448 logs (``euroc_imu_gt``, 9 sequences, judged by
their ground truth, plus ``V1_01_easy_static_95``): 99 % of the 207 windows at rest
(< 5 mm, < 0.5 deg) pass, 2 of the 3811 moving ones (> 5 cm or > 3 deg) do, both slow
near-constant-velocity glides that no IMU test can tell from rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.data.types import ImuSamples
from avio.errors import ConfigError

ACC_STD_MAX = 0.4  # m/s^2, std of the 50 ms block means of the accelerometer (vector norm)
GYRO_STD_MAX = 0.04  # rad/s, the same for the gyro
SMOOTH_S = 0.05  # s, block length of the means the std is taken over
MIN_BLOCKS = 8  # fewer block means give no meaningful std


@dataclass(frozen=True)
class StaticInit:
    """A state at rest: R_wb (yaw 0), the gyro bias, a zero accel bias, at time ``t_ns``."""

    R_wb: np.ndarray  # (3, 3)
    bias_gyro: np.ndarray  # (3,)
    bias_acc: np.ndarray  # (3,) zero (or the given prior): not separable from the tilt
    t_ns: int  # the state's time: the end of the window
    acc_std: float  # m/s^2, the stillness statistic of the window (block means)
    gyro_std: float  # rad/s
    gravity_measured: float  # m/s^2, |mean accelerometer| (a check of the accel scale)

    @property
    def p_wb(self) -> np.ndarray:
        """Position: the origin."""
        return np.zeros(3)

    @property
    def v_w(self) -> np.ndarray:
        """Velocity: zero (at rest)."""
        return np.zeros(3)


def rotation_from_up(up_b: np.ndarray) -> np.ndarray:
    """R_wb with zero yaw (R = Ry(pitch) Rx(roll), ZYX Euler) mapping the body vector ``up_b``
    to world +z; shared with the visual-inertial alignment so both give the same world frame."""
    u = np.asarray(up_b, dtype=np.float64)
    n = float(np.linalg.norm(u))
    if u.shape != (3,) or not np.isfinite(n) or n == 0.0:
        raise ConfigError(f"up direction must be a finite non-zero (3,) vector, got {u}")
    u = u / n
    # The third row of Ry(pitch) Rx(roll) is (-sin p, cos p sin r, cos p cos r) = u.
    pitch = np.arctan2(-u[0], np.hypot(u[1], u[2]))
    roll = np.arctan2(u[1], u[2])
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Ry @ Rx


def _block_size(t_ns: np.ndarray, smooth_s: float) -> int:
    """Samples per ``smooth_s`` block at the samples' median rate (at least 1)."""
    dt = float(np.median(np.diff(t_ns))) * 1e-9
    return max(1, int(round(smooth_s / dt)))


def _block_std(x: np.ndarray, b: int) -> float:
    """RMS distance of the means of consecutive b-sample blocks of x (N, 3) from their mean."""
    n = (len(x) // b) * b
    m = x[:n].reshape(-1, b, 3).mean(1)
    return float(np.sqrt(((m - m.mean(0)) ** 2).sum(1).mean()))


def _check_samples(samples: ImuSamples) -> None:
    if not isinstance(samples, ImuSamples):
        raise ConfigError(f"expected ImuSamples, got {type(samples).__name__}")
    if len(samples) >= 2 and np.any(np.diff(samples.t_ns) <= 0):
        raise ConfigError("IMU timestamps must be strictly increasing")


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be positive and finite, got {value}")


def imu_stillness(samples: ImuSamples, smooth_s: float = SMOOTH_S) -> tuple[float, float]:
    """(acc_std m/s^2, gyro_std rad/s) over ``samples``: RMS spread of their block means;
    inf when the samples hold fewer than ``MIN_BLOCKS`` blocks."""
    _check_samples(samples)
    if not (np.isfinite(smooth_s) and smooth_s >= 0):
        raise ConfigError(f"smooth_s must be >= 0, got {smooth_s}")
    if len(samples) < 2:
        return float("inf"), float("inf")
    b = _block_size(samples.t_ns, smooth_s)
    if len(samples) < MIN_BLOCKS * b:
        return float("inf"), float("inf")
    return _block_std(samples.acc, b), _block_std(samples.gyro, b)


def is_still(
    samples: ImuSamples,
    acc_std_max: float = ACC_STD_MAX,
    gyro_std_max: float = GYRO_STD_MAX,
    smooth_s: float = SMOOTH_S,
) -> bool:
    """True when both the accelerometer and the gyro spread (``imu_stillness``) are below
    their thresholds: the platform is at rest (or in uniform motion, which no IMU can tell)."""
    _check_positive(acc_std_max=acc_std_max, gyro_std_max=gyro_std_max)
    acc_std, gyro_std = imu_stillness(samples, smooth_s)
    return bool(acc_std < acc_std_max and gyro_std < gyro_std_max)


def static_initialize(
    samples: ImuSamples,
    gravity: float = 9.81,
    acc_std_max: float = ACC_STD_MAX,
    min_duration_s: float = 0.8,
    *,
    gyro_std_max: float = GYRO_STD_MAX,
    window_s: float = 1.0,
    smooth_s: float = SMOOTH_S,
    max_gravity_error: float = 0.1,
    bias_acc: np.ndarray | None = None,
) -> StaticInit | None:
    """Initial state from the first ``window_s`` of ``samples`` if the platform is still there.

    None (no exception) when the window is shorter than ``min_duration_s``, not still, or its
    mean specific force is more than ``max_gravity_error`` (relative) off ``gravity``. A known
    accelerometer bias (calibration, an earlier run) may be given: it is removed before the tilt.
    """
    _check_samples(samples)
    ba = np.zeros(3) if bias_acc is None else np.asarray(bias_acc, dtype=np.float64)
    if ba.shape != (3,) or not np.all(np.isfinite(ba)):
        raise ConfigError(f"bias_acc must be a finite (3,) vector, got {ba.shape}")
    _check_positive(gravity=gravity, acc_std_max=acc_std_max, gyro_std_max=gyro_std_max,
                    window_s=window_s, max_gravity_error=max_gravity_error)
    if not (np.isfinite(min_duration_s) and 0 <= min_duration_s <= window_s):
        raise ConfigError(
            f"min_duration_s must lie in [0, window_s={window_s}], got {min_duration_s}")
    if len(samples) < 2:
        return None
    t = samples.t_ns
    stop = int(np.searchsorted(t, t[0] + int(round(window_s * 1e9)), side="right"))
    win = samples.slice(0, stop)
    if (int(win.t_ns[-1]) - int(win.t_ns[0])) * 1e-9 < min_duration_s or len(win) < 2:
        return None
    acc_std, gyro_std = imu_stillness(win, smooth_s)
    if not (acc_std < acc_std_max and gyro_std < gyro_std_max):
        return None
    f = win.acc.mean(0) - ba
    g_meas = float(np.linalg.norm(f))
    if abs(g_meas - gravity) > max_gravity_error * gravity:
        return None
    return StaticInit(
        R_wb=rotation_from_up(f),
        bias_gyro=win.gyro.mean(0),
        bias_acc=ba.copy(),
        t_ns=int(win.t_ns[-1]),
        acc_std=acc_std,
        gyro_std=gyro_std,
        gravity_measured=g_meas,
    )
