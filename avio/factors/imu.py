"""GTSAM IMU constraints for the back end: ImuFactor at the predicted bias (learned mode, with
``bias_prior_factor``) or CombinedImuFactor (random-walk mode, the paper's I_RW baseline).

Samples are integrated exactly as ``avio.imu.preintegration`` does (sample k held over
``t_{k+1} - t_k``), so the torch residuals see the same constraint. ``integrate_measurements``
is the one integration loop, over (acc, gyro, dt) arrays: ``pim_from_samples`` and
``combined_pim_from_samples`` feed it one ``ImuSamples`` interval, and the back end's
``avio.backend.gtsam_window.make_pim`` the valid samples of a window's padded interval.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ArgumentError
from avio.imu.params import combined_preintegration_params, preintegration_params

BiasLike = gtsam.imuBias.ConstantBias | tuple[Sequence[float], Sequence[float]]


def to_constant_bias(bias: BiasLike) -> gtsam.imuBias.ConstantBias:
    """A ``ConstantBias`` from itself or from an (acc(3), gyro(3)) pair."""
    if isinstance(bias, gtsam.imuBias.ConstantBias):
        return bias
    acc, gyro = bias
    return gtsam.imuBias.ConstantBias(np.asarray(acc, dtype=np.float64).reshape(3),
                                      np.asarray(gyro, dtype=np.float64).reshape(3))


def integrate_measurements(pim, acc, gyro, dt):  # noqa: ANN001, ANN201 - gtsam pim types
    """Integrate sample k (acc (N, 3), gyro (N, 3)) held over ``dt[k]`` s (dt (N,)) into ``pim``.

    The one IMU integration loop of the GTSAM factors; ``pim`` is a
    ``gtsam.PreintegratedImuMeasurements`` or ``PreintegratedCombinedMeasurements``, returned.
    """
    acc = np.asarray(acc, dtype=np.float64)
    gyro = np.asarray(gyro, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    n = dt.shape[0] if dt.ndim == 1 else -1
    if n < 0 or acc.shape != (n, 3) or gyro.shape != (n, 3):
        raise ArgumentError(f"acc and gyro must be (N, 3) and dt (N,), got {acc.shape}, "
                         f"{gyro.shape}, {dt.shape}")
    for k in range(n):
        pim.integrateMeasurement(acc[k], gyro[k], float(dt[k]))
    return pim


def _integrate(pim, samples: ImuSamples):  # noqa: ANN001, ANN202 - gtsam pim types
    if len(samples) < 2:
        raise ArgumentError(f"an IMU factor needs at least 2 samples, got {len(samples)}")
    dts = np.diff(samples.t_ns).astype(np.float64) * 1e-9
    if np.any(dts <= 0):
        raise ArgumentError("IMU timestamps must increase strictly")
    return integrate_measurements(pim, samples.acc[:-1], samples.gyro[:-1], dts)


def pim_from_samples(
    samples: ImuSamples, bias_acc: Sequence[float], bias_gyro: Sequence[float], noise: ImuNoise
) -> gtsam.PreintegratedImuMeasurements:
    """GTSAM preintegration of one interval at the (predicted) bias, never re-integrated."""
    pim = gtsam.PreintegratedImuMeasurements(preintegration_params(noise),
                                             to_constant_bias((bias_acc, bias_gyro)))
    return _integrate(pim, samples)


def imu_factor(
    kx_i: int, kv_i: int, kx_j: int, kv_j: int, kb_i: int,
    pim: gtsam.PreintegratedImuMeasurements,
) -> gtsam.ImuFactor:
    """ImuFactor between pose/velocity keys i and j with bias key b_i (learned-bias mode)."""
    return gtsam.ImuFactor(kx_i, kv_i, kx_j, kv_j, kb_i, pim)


def combined_pim_from_samples(
    samples: ImuSamples, bias: BiasLike, noise: ImuNoise
) -> gtsam.PreintegratedCombinedMeasurements:
    """GTSAM combined preintegration (bias random walk in the covariance) of one interval."""
    pim = gtsam.PreintegratedCombinedMeasurements(combined_preintegration_params(noise),
                                                  to_constant_bias(bias))
    return _integrate(pim, samples)


def combined_imu_factor(
    kx_i: int, kv_i: int, kx_j: int, kv_j: int, kb_i: int, kb_j: int,
    samples: ImuSamples, bias: BiasLike, noise: ImuNoise,
) -> gtsam.CombinedImuFactor:
    """CombinedImuFactor (random-walk bias, I_RW baseline) integrated at ``bias``."""
    pim = combined_pim_from_samples(samples, bias, noise)
    return gtsam.CombinedImuFactor(kx_i, kv_i, kx_j, kv_j, kb_i, kb_j, pim)
