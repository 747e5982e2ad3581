"""Sensor faults in an IMU log that a VIO user expects to survive, repaired with a warning.

What is repaired (each logged once per file on the ``avio.data`` logger, never silent):

- samples with NaN or infinite values are dropped;
- a sample whose timestamp equals the previous one's is dropped (timestamps that go backwards
  stay a :class:`~avio.errors.TimestampError`: the log's order cannot be trusted);
- spikes, single samples far from the median of their neighbours, are dropped. The bounds are
  3x the largest such deviation in the real EuRoC logs (ADIS16448: 1.2 rad/s and 19 m/s² on
  MH_03/MH_04, the rest well under), so clean real data is left untouched;
- gaps up to ``max_imu_gap_s`` inside the frames' span are bridged by linear interpolation at
  the log's own rate (:func:`bridge_gaps`); longer ones stay an ImuGapError (avio.data.sequence).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from avio.data.types import ImuSamples
from avio.errors import DataError, TimestampError

log = logging.getLogger("avio.data")

#: A sample farther than this from the median of the 5 samples around it is a spike.
SPIKE_GYRO_RAD_S = 4.0
SPIKE_ACC_M_S2 = 60.0
#: Gaps longer than this many nominal sample periods are filled by :func:`bridge_gaps`.
BRIDGE_MIN_PERIODS = 3.0


def warn(path: str | Path, problem: str) -> None:
    """Log ``warning: <file>: <problem>`` (the one-line form of the errors, for repairs)."""
    log.warning("warning: %s: %s", path, problem)


def drop_bad_rows(path: Path, t_ns: np.ndarray, vals: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Rows of an IMU log without non-finite values or a repeated timestamp (warned)."""
    finite = np.all(np.isfinite(vals), axis=1)
    if not finite.all():
        first = int(np.argmin(finite))
        warn(path, f"dropped {int((~finite).sum())} IMU samples with NaN or infinite values "
                   f"(first at t={t_ns[first]})")
        t_ns, vals = t_ns[finite], vals[finite]
    if t_ns.size == 0:
        raise DataError(path, "no IMU sample with finite values")
    dt = np.diff(t_ns)
    back = np.nonzero(dt < 0)[0]
    if back.size:
        i = int(back[0])
        raise TimestampError(path, f"timestamps not increasing at sample {i + 2}: "
                                   f"{t_ns[i]} then {t_ns[i + 1]}")
    dup = np.concatenate([[False], dt == 0])
    if dup.any():
        warn(path, f"dropped {int(dup.sum())} IMU samples repeating the previous timestamp "
                   f"(first at t={t_ns[int(np.argmax(dup))]})")
        t_ns, vals = t_ns[~dup], vals[~dup]
    return t_ns, vals


def drop_spikes(path: Path, imu: ImuSamples) -> ImuSamples:
    """``imu`` without isolated spikes (see the module doc for the bounds), warned."""
    n = len(imu)
    if n < 5:
        return imu
    spike = np.zeros(n, dtype=bool)
    for x, bound in ((imu.gyro, SPIKE_GYRO_RAD_S), (imu.acc, SPIKE_ACC_M_S2)):
        med = np.median(sliding_window_view(x, 5, axis=0), axis=-1)
        spike[2:-2] |= np.linalg.norm(x[2:-2] - med, axis=1) > bound
    if not spike.any():
        return imu
    first = int(np.argmax(spike))
    warn(path, f"dropped {int(spike.sum())} IMU spike samples (more than {SPIKE_GYRO_RAD_S} "
               f"rad/s or {SPIKE_ACC_M_S2} m/s^2 from their neighbours; first at "
               f"t={imu.t_ns[first]})")
    keep = ~spike
    return ImuSamples(imu.t_ns[keep], imu.gyro[keep], imu.acc[keep])


def bridge_gaps(path: Path, imu: ImuSamples, t0_ns: int, t1_ns: int, max_gap_ns: float
                ) -> ImuSamples:
    """``imu`` with the gaps between ``BRIDGE_MIN_PERIODS`` periods and ``max_gap_ns`` that
    touch [t0, t1] filled by linear interpolation at the median sample period (warned)."""
    t = imu.t_ns
    if len(t) < 2:
        return imu
    period = float(np.median(np.diff(t)))
    gaps = np.diff(t)
    fill = np.nonzero((gaps > BRIDGE_MIN_PERIODS * period) & (gaps <= max_gap_ns)
                      & (t[1:] > t0_ns) & (t[:-1] < t1_ns))[0]
    if fill.size == 0:
        return imu
    step = int(round(period))
    new_t = [t[i] + step * np.arange(1, int(round((t[i + 1] - t[i]) / step)), dtype=np.int64)
             for i in fill]
    t_all = np.sort(np.concatenate([t, *new_t]))
    rel, rel_all = (t - t[0]).astype(np.float64), (t_all - t[0]).astype(np.float64)
    gyro = np.stack([np.interp(rel_all, rel, imu.gyro[:, k]) for k in range(3)], axis=1)
    acc = np.stack([np.interp(rel_all, rel, imu.acc[:, k]) for k in range(3)], axis=1)
    longest = float(gaps[fill].max()) * 1e-9
    warn(path, f"bridged {fill.size} IMU gaps (longest {longest:.3f} s, first after "
               f"t={t[fill[0]]}) by linear interpolation")
    return ImuSamples(t_all, gyro, acc)
