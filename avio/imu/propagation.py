"""IMU propagation of one navigation state over a stretch of raw samples.

Used to predict the state at a new frame from the last optimised one (initial matches, the
initialiser's checks). The samples are preintegrated at the given bias as
``avio.imu.preintegration``'s tangent scheme does (GTSAM's numbers; the mean only, in C++,
since a frame needs no covariance) and composed with the state as GTSAM's
``PreintegratedImuMeasurements.predict`` does without Coriolis terms:

    R_j = R_i dR,   p_j = p_i + v_i T + g T^2 / 2 + R_i dp,   v_j = v_i + g T + R_i dv.
"""

from __future__ import annotations

import numpy as np

from avio import _cpp
from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError


def _vec3(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be a finite (3,) vector, got shape {a.shape}")
    return a


def propagate(
    R_wb: np.ndarray,
    p_wb: np.ndarray,
    v_w: np.ndarray,
    samples: ImuSamples,
    bias_acc: np.ndarray,
    bias_gyro: np.ndarray,
    params: ImuNoise,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State (R (3,3), p (3,), v (3,)) at the last time of ``samples`` from the state at its first.

    ``samples`` is cut as by ``imu_between`` (both boundary samples; step k holds sample k over
    t_{k+1} - t_k); a single sample is an empty interval and returns the state unchanged.
    """
    R = np.asarray(R_wb, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ConfigError(f"R_wb must be a finite (3, 3) matrix, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ConfigError("R_wb is not a rotation matrix (R^T R != I)")
    p = _vec3(p_wb, "p_wb")
    v = _vec3(v_w, "v_w")
    ba = _vec3(bias_acc, "bias_acc")
    bg = _vec3(bias_gyro, "bias_gyro")
    if not isinstance(samples, ImuSamples) or len(samples) < 1:
        raise ConfigError("propagate needs an ImuSamples record with at least one sample")
    if len(samples) == 1:
        return R.copy(), p.copy(), v.copy()
    if np.any(np.diff(samples.t_ns) <= 0):
        raise ConfigError("IMU timestamps must be strictly increasing")
    dR, dp, dv, T = _preintegrated_mean(samples, ba, bg)
    g = params.gravity_vector
    return R @ dR, p + v * T + 0.5 * g * T * T + R @ dp, v + g * T + R @ dv


def _preintegrated_mean(samples: ImuSamples, ba: np.ndarray, bg: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """GTSAM's tangent preintegration (dR, dp, dv, T) without covariance or bias Jacobians, in
    C++ (``cpp_factors/include/avio_cpp/imu_mean.hpp``): ~10 us a frame interval, where the
    same loop in numpy took ~4 ms of small-array calls."""
    dR, dp, dv, T = _cpp.imu_preintegrated_mean(samples.t_ns, samples.acc, samples.gyro, ba, bg)
    return np.asarray(dR), np.asarray(dp), np.asarray(dv), float(T)
