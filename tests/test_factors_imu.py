"""GTSAM IMU factor builders: their errors equal the torch residuals for random states."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from helpers import EUROC_IMU_GT, require
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.csv_io import read_imu_csv, read_imu_noise
from avio.data.types import ImuNoise
from avio.factors.imu import (
    combined_imu_factor,
    combined_pim_from_samples,
    imu_factor,
    pim_from_samples,
    to_constant_bias,
)
from avio.geometry import so3
from avio.imu.params import combined_preintegration_params, preintegration_params
from avio.imu.preintegration import intervals_from_samples, preintegrate, preintegrate_samples
from avio.imu.residuals import combined_residual_covariance, imu_residual, residual_covariance

X, V, Bk = (lambda i, c=c: gtsam.symbol(c, i) for c in "xvb")


@pytest.fixture(scope="module")
def real_imu():  # noqa: ANN201
    root = require(EUROC_IMU_GT / "V2_02_medium" / "mav0" / "imu0")
    params = read_imu_noise(root / "sensor.yaml")
    return read_imu_csv(root / "data.csv"), params


def _state(rng: np.random.Generator, scale: float = 1.0):  # noqa: ANN202
    R = so3.exp(torch.tensor(rng.normal(size=(1, 3)) * scale))
    return R, torch.tensor(rng.normal(size=(1, 3))), torch.tensor(rng.normal(size=(1, 3)))


def _pose(R: torch.Tensor, p: torch.Tensor) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(R[0].numpy()), p[0].numpy())


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 40))
def test_torch_residual_equals_gtsam_factor_errors(real_imu, seed: int, n: int) -> None:
    imu, params = real_imu
    rng = np.random.default_rng(seed)
    s = int(rng.integers(0, len(imu) - n - 1))
    seg = imu.slice(s, s + n + 1)
    ba, bg = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01
    pre = preintegrate_samples([seg], torch.tensor(ba)[None], torch.tensor(bg)[None], params)
    (R_i, p_i, v_i), (R_j, p_j, v_j) = _state(rng), _state(rng)
    b_a = torch.tensor(ba + rng.normal(size=3) * 0.05)[None]
    b_g = torch.tensor(bg + rng.normal(size=3) * 0.005)[None]
    r = imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, pre, b_a, b_g, params.gravity_vector)[0].numpy()

    pim = pim_from_samples(seg, ba, bg, params)
    f = imu_factor(X(0), V(0), X(1), V(1), Bk(0), pim)
    bias = to_constant_bias((b_a[0].numpy(), b_g[0].numpy()))
    args = (_pose(R_i, p_i), v_i[0].numpy(), _pose(R_j, p_j), v_j[0].numpy())
    np.testing.assert_allclose(f.evaluateError(*args, bias), r, rtol=0, atol=1e-9)
    fc = combined_imu_factor(X(0), V(0), X(1), V(1), Bk(0), Bk(1), seg, (ba, bg), params)
    bias_j = to_constant_bias((b_a[0].numpy() + 0.01, b_g[0].numpy()))
    ec = fc.evaluateError(*args, bias, bias_j)
    np.testing.assert_allclose(ec[:9], r, rtol=0, atol=1e-9)
    # gtsam 4.3 CombinedImuFactor bias rows are b_i - b_j, [acc, gyro]
    np.testing.assert_allclose(ec[9:], [-0.01] * 3 + [0] * 3, atol=1e-12)


def test_factor_error_is_whitened_torch_residual(real_imu) -> None:
    imu, params = real_imu
    rng = np.random.default_rng(5)
    seg = imu.slice(2000, 2021)
    z = np.zeros(3)
    pre = preintegrate_samples([seg], torch.zeros(1, 3, dtype=torch.float64),
                               torch.zeros(1, 3, dtype=torch.float64), params)
    (R_i, p_i, v_i), (R_j, p_j, v_j) = _state(rng, 0.1), _state(rng, 0.1)
    zt = torch.zeros(1, 3, dtype=torch.float64)
    r = imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, pre, zt, zt, params.gravity_vector)[0].numpy()
    C = residual_covariance(pre)[0].numpy()
    expected = 0.5 * r @ np.linalg.solve(C, r)
    f = imu_factor(X(0), V(0), X(1), V(1), Bk(0), pim_from_samples(seg, z, z, params))
    values = gtsam.Values()
    values.insert(X(0), _pose(R_i, p_i))
    values.insert(V(0), v_i[0].numpy())
    values.insert(X(1), _pose(R_j, p_j))
    values.insert(V(1), v_j[0].numpy())
    values.insert(Bk(0), gtsam.imuBias.ConstantBias())
    assert f.error(values) == pytest.approx(expected, rel=1e-8)


def test_params_pin_the_component_wise_chart_and_densities() -> None:
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.0017, acc_random_walk=0.003,
                      gyro_random_walk=2e-5, integration_sigma=1e-3)
    for p in (preintegration_params(params), combined_preintegration_params(params)):
        assert p.getImuFactorErrorMode() == gtsam.ImuFactorErrorMode.ComponentWise
        np.testing.assert_allclose(p.getAccelerometerCovariance(), np.eye(3) * 4e-4)
        np.testing.assert_allclose(p.getGyroscopeCovariance(), np.eye(3) * 0.0017**2)
        np.testing.assert_allclose(p.getIntegrationCovariance(), np.eye(3) * 1e-6)
        np.testing.assert_allclose(p.n_gravity, [0, 0, -9.81])
    pc = combined_preintegration_params(params)
    np.testing.assert_allclose(pc.getBiasAccCovariance(), np.eye(3) * 0.003**2)
    np.testing.assert_allclose(pc.getBiasOmegaCovariance(), np.eye(3) * 4e-10)


def test_builders_reject_short_or_unordered_samples(real_imu) -> None:
    imu, params = real_imu
    with pytest.raises(ValueError, match="at least 2"):
        pim_from_samples(imu.slice(0, 1), np.zeros(3), np.zeros(3), params)
    bad = imu.slice(0, 3)
    bad = type(bad)(bad.t_ns[::-1].copy(), bad.gyro, bad.acc)
    with pytest.raises(ValueError, match="increase"):
        pim_from_samples(bad, np.zeros(3), np.zeros(3), params)


def test_combined_covariance_matches_gtsam(real_imu) -> None:
    """The 15x15 random-walk covariance and the CombinedImuFactor noise, in torch."""
    imu, params = real_imu
    segs = [imu.slice(s, s + n + 1) for s, n in [(100, 1), (4000, 20), (9000, 40)]]
    rng = np.random.default_rng(2)
    ba, bg = rng.normal(size=(3, 3)) * 0.1, rng.normal(size=(3, 3)) * 0.01
    acc, gyro, dt, mask = intervals_from_samples(segs)
    pre = preintegrate(acc, gyro, dt, torch.tensor(ba), torch.tensor(bg), params, mask=mask,
                       combined=True)
    plain = preintegrate(acc, gyro, dt, torch.tensor(ba), torch.tensor(bg), params, mask=mask)
    torch.testing.assert_close(pre.cov, plain.cov, rtol=0, atol=0)  # same 9x9 output
    R = combined_residual_covariance(pre)
    for i, seg in enumerate(segs):
        pim = combined_pim_from_samples(seg, (ba[i], bg[i]), params)
        C = pim.preintMeasCov()
        assert np.abs(pre.cov_combined[i].numpy() - C).max() <= 1e-9 * np.abs(C).max()
        RC = pim.residualCovariance()
        assert np.abs(R[i].numpy() - RC).max() <= 1e-9 * np.abs(RC).max()
        if len(seg) > 2:  # one sample: too ill-conditioned for the noise model's round trip
            f = combined_imu_factor(X(0), V(0), X(1), V(1), Bk(0), Bk(1), seg, (ba[i], bg[i]),
                                    params)
            N = f.noiseModel().covariance()
            assert np.abs(R[i].numpy() - N).max() <= 1e-6 * np.abs(N).max()
    with pytest.raises(ValueError, match="combined=True"):
        combined_residual_covariance(plain)
