"""IMU slicing between two times with linearly interpolated boundary samples.

Consecutive calls ``imu_between(imu, t0, t1)``, ``imu_between(imu, t1, t2)`` share the sample at
``t1`` exactly, so the intervals tile time with nothing lost or counted twice (a sample is
integrated over the step that follows it).
"""

from __future__ import annotations

import numpy as np

from avio.data.types import ImuSamples
from avio.errors import ArgumentError


def interpolate_imu(imu: ImuSamples, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accel linearly interpolated at ``t_ns`` (must lie within the IMU's time span)."""
    t = imu.t_ns
    if t_ns < t[0] or t_ns > t[-1]:
        raise ArgumentError(f"time {t_ns} outside the IMU span [{t[0]}, {t[-1]}]")
    j = int(np.searchsorted(t, t_ns, side="left"))
    if t[j] == t_ns:
        return imu.gyro[j].copy(), imu.acc[j].copy()
    i = j - 1
    a = (t_ns - t[i]) / (t[j] - t[i])
    return (1 - a) * imu.gyro[i] + a * imu.gyro[j], (1 - a) * imu.acc[i] + a * imu.acc[j]


def imu_between(imu: ImuSamples, t0_ns: int, t1_ns: int) -> ImuSamples:
    """Samples with t0 < t < t1 plus interpolated samples at exactly t0 and t1 (t0 < t1)."""
    if not t1_ns > t0_ns:
        raise ArgumentError(f"empty interval [{t0_ns}, {t1_ns}]")
    g0, a0 = interpolate_imu(imu, t0_ns)
    g1, a1 = interpolate_imu(imu, t1_ns)
    lo = int(np.searchsorted(imu.t_ns, t0_ns, side="right"))
    hi = int(np.searchsorted(imu.t_ns, t1_ns, side="left"))
    t = np.concatenate([[t0_ns], imu.t_ns[lo:hi], [t1_ns]]).astype(np.int64)
    gyro = np.concatenate([g0[None], imu.gyro[lo:hi], g1[None]])
    acc = np.concatenate([a0[None], imu.acc[lo:hi], a1[None]])
    return ImuSamples(t, gyro, acc)


def imu_of_frame(imu: ImuSamples, t_prev_ns: int | None, t_ns: int) -> ImuSamples:
    """The IMU a frame at ``t_ns`` carries: from the previous frame's time ``t_prev_ns`` with
    interpolated ends, or one sample interpolated at ``t_ns`` for the first frame (None)."""
    if t_prev_ns is None:
        g, a = interpolate_imu(imu, t_ns)
        return ImuSamples(np.array([t_ns], dtype=np.int64), g[None], a[None])
    return imu_between(imu, t_prev_ns, t_ns)
