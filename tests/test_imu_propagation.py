"""IMU propagation: equal to GTSAM's PreintegratedImuMeasurements.predict, identity when empty."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.geometry.so3_np import so3_exp
from avio.imu.params import preintegration_params
from avio.imu.propagation import propagate

PARAMS = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                  gyro_random_walk=1.9e-5)


def _random_case(seed: int, n: int) -> tuple:
    rng = np.random.default_rng(seed)
    t_ns = np.cumsum(np.r_[rng.integers(0, 10**9), rng.integers(3_000_000, 7_000_000, n - 1)])
    samples = ImuSamples(t_ns.astype(np.int64), rng.normal(0, 1.0, (n, 3)),
                         rng.normal(0, 3.0, (n, 3)) + [0, 0, 9.81])
    R = so3_exp(rng.normal(0, 1.0, 3))
    p, v = rng.normal(0, 2.0, 3), rng.normal(0, 1.0, 3)
    ba, bg = rng.normal(0, 0.1, 3), rng.normal(0, 0.02, 3)
    return R, p, v, samples, ba, bg


def _gtsam_predict(R, p, v, samples, ba, bg, params):  # noqa: ANN001, ANN202
    bias = gtsam.imuBias.ConstantBias(ba, bg)
    pim = gtsam.PreintegratedImuMeasurements(preintegration_params(params), bias)
    for k in range(len(samples) - 1):
        dt = (samples.t_ns[k + 1] - samples.t_ns[k]) * 1e-9
        pim.integrateMeasurement(samples.acc[k], samples.gyro[k], dt)
    out = pim.predict(gtsam.NavState(gtsam.Rot3(R), p, v), bias)
    return out.attitude().matrix(), out.position(), out.velocity()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 60))
def test_matches_gtsam_predict(seed: int, n: int) -> None:
    R, p, v, samples, ba, bg = _random_case(seed, n)
    R1, p1, v1 = propagate(R, p, v, samples, ba, bg, PARAMS)
    R2, p2, v2 = _gtsam_predict(R, p, v, samples, ba, bg, PARAMS)
    np.testing.assert_allclose(R1, R2, atol=1e-9)
    np.testing.assert_allclose(p1, p2, atol=1e-9)
    np.testing.assert_allclose(v1, v2, atol=1e-9)


def test_other_gravity_matches_gtsam() -> None:
    params = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                      gyro_random_walk=1.9e-5, gravity=9.79)
    R, p, v, samples, ba, bg = _random_case(7, 40)
    for a, b in zip(propagate(R, p, v, samples, ba, bg, params),
                    _gtsam_predict(R, p, v, samples, ba, bg, params), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_single_sample_returns_state_unchanged() -> None:
    R, p, v, samples, ba, bg = _random_case(3, 5)
    R1, p1, v1 = propagate(R, p, v, samples.slice(0, 1), ba, bg, PARAMS)
    np.testing.assert_array_equal(R1, R)
    np.testing.assert_array_equal(p1, p)
    np.testing.assert_array_equal(v1, v)


def test_free_fall_at_rest() -> None:
    """Accelerometer reading exactly -g in the body: the state stays put."""
    t = np.arange(0, 201) * 5_000_000
    R = so3_exp(np.array([0.3, -0.2, 1.0]))
    f = R.T @ np.array([0.0, 0.0, 9.81])
    samples = ImuSamples(t.astype(np.int64), np.zeros((201, 3)), np.tile(f, (201, 1)))
    R1, p1, v1 = propagate(R, np.ones(3), np.zeros(3), samples, np.zeros(3), np.zeros(3), PARAMS)
    np.testing.assert_allclose(R1, R, atol=1e-12)
    np.testing.assert_allclose(p1, np.ones(3), atol=1e-12)
    np.testing.assert_allclose(v1, np.zeros(3), atol=1e-12)


def test_bad_arguments_raise_config_error() -> None:
    R, p, v, samples, ba, bg = _random_case(1, 5)
    with pytest.raises(ConfigError):
        propagate(R[:2], p, v, samples, ba, bg, PARAMS)
    with pytest.raises(ConfigError):
        propagate(2 * R, p, v, samples, ba, bg, PARAMS)
    with pytest.raises(ConfigError):
        propagate(R, p[:2], v, samples, ba, bg, PARAMS)
    with pytest.raises(ConfigError):
        propagate(R, p, v, samples.slice(0, 0), ba, bg, PARAMS)
    bad = ImuSamples(samples.t_ns[::-1].copy(), samples.gyro, samples.acc)
    with pytest.raises(ConfigError):
        propagate(R, p, v, bad, ba, bg, PARAMS)
