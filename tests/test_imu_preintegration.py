"""Torch preintegration: agreement with gtsam on real EuRoC IMU, gradients, padding, merging."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from helpers import EUROC_IMU_GT, require
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.csv_io import read_imu_csv, read_imu_noise
from avio.data.imu_interp import imu_between
from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.geometry import so3
from avio.imu.params import preintegration_params
from avio.imu.preintegration import (
    _dexp_apply_jacobian,
    intervals_from_samples,
    merge_samples,
    preintegrate,
    preintegrate_samples,
)

SEQ = "V1_02_medium"


@pytest.fixture(scope="module")
def real_imu() -> tuple[ImuSamples, ImuNoise]:
    root = require(EUROC_IMU_GT / SEQ / "mav0" / "imu0")
    params = read_imu_noise(root / "sensor.yaml")
    return read_imu_csv(root / "data.csv"), params


def _gtsam_pim(seg: ImuSamples, ba: np.ndarray, bg: np.ndarray, params: ImuNoise):
    pim = gtsam.PreintegratedImuMeasurements(preintegration_params(params),
                                             gtsam.imuBias.ConstantBias(ba, bg))
    for k in range(len(seg) - 1):
        pim.integrateMeasurement(seg.acc[k], seg.gyro[k], (seg.t_ns[k + 1] - seg.t_ns[k]) * 1e-9)
    return pim


def _gtsam_bias_jacobians(pim) -> np.ndarray:  # noqa: ANN001
    """(9, 6) d[theta, p, v]/d[ba, bg] from predict's Jacobian at the identity state.

    At the identity, predict = retract(I, xi) with xi linear in the bias, and the NavState chart
    maps d[theta, p, v] through diag(Jr(theta), R^T, R^T): undo it.
    """
    H1, H2 = np.zeros((9, 9), order="F"), np.zeros((9, 6), order="F")
    pim.predict(gtsam.NavState(), pim.biasHat(), H1, H2)
    theta = pim.preintegrated()[:3]
    R = pim.deltaRij().matrix()
    M = np.zeros((9, 9))
    M[:3, :3] = np.linalg.inv(so3.right_jacobian(torch.tensor(theta)).numpy())
    M[3:6, 3:6] = R
    M[6:9, 6:9] = R
    return M @ H2


def test_matches_gtsam_on_real_imu(real_imu) -> None:
    imu, params = real_imu
    rng = np.random.default_rng(3)
    lengths = [1, 2, 3, 7, 10, 20, 33, 40]
    segs = []
    for n in lengths:
        s = int(rng.integers(0, len(imu) - 60))
        segs.append(imu.slice(s, s + n + 1))
    ba = rng.normal(size=(len(segs), 3)) * 0.1
    bg = rng.normal(size=(len(segs), 3)) * 0.01
    pre = preintegrate_samples(segs, torch.tensor(ba), torch.tensor(bg), params)
    for i, seg in enumerate(segs):
        pim = _gtsam_pim(seg, ba[i], bg[i], params)
        assert abs(pre.dt[i].item() - pim.deltaTij()) < 1e-12
        np.testing.assert_allclose(pre.vector[i].numpy(), pim.preintegrated(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(pre.dR[i].numpy(), pim.deltaRij().matrix(), atol=1e-9)
        np.testing.assert_allclose(pre.dp[i].numpy(), pim.deltaPij(), atol=1e-9)
        np.testing.assert_allclose(pre.dv[i].numpy(), pim.deltaVij(), atol=1e-9)
        C = pim.preintMeasCov()
        assert np.abs(pre.cov[i].numpy() - C).max() <= 1e-9 * np.abs(C).max()
        H = _gtsam_bias_jacobians(pim)
        np.testing.assert_allclose(pre.H_bias_acc[i].numpy(), H[:, :3], atol=1e-9)
        np.testing.assert_allclose(pre.H_bias_gyro[i].numpy(), H[:, 3:], atol=1e-9)


def test_corrected_matches_gtsam_predict(real_imu) -> None:
    """First-order bias update equals gtsam's biasCorrectedDelta (seen through predict)."""
    imu, params = real_imu
    seg = imu.slice(5000, 5041)
    ba, bg = np.array([0.05, -0.1, 0.08]), np.array([0.002, -0.01, 0.004])
    pre = preintegrate_samples([seg], torch.tensor(ba)[None], torch.tensor(bg)[None], params)
    pim = _gtsam_pim(seg, ba, bg, params)
    dba, dbg = np.array([0.02, 0.01, -0.03]), np.array([-0.003, 0.001, 0.002])
    pred = pim.predict(gtsam.NavState(), gtsam.imuBias.ConstantBias(ba + dba, bg + dbg))
    dR, dp, dv = pre.corrected(torch.tensor(ba + dba)[None], torch.tensor(bg + dbg)[None])
    T, g = pim.deltaTij(), params.gravity_vector
    np.testing.assert_allclose(dR[0].numpy(), pred.attitude().matrix(), atol=1e-12)
    np.testing.assert_allclose(dp[0].numpy() + 0.5 * g * T * T, pred.position(), atol=1e-12)
    np.testing.assert_allclose(dv[0].numpy() + g * T, pred.velocity(), atol=1e-12)
    # ... and the correction is a good first-order approximation of re-integrating.
    re = preintegrate_samples([seg], torch.tensor(ba + dba)[None], torch.tensor(bg + dbg)[None],
                              params)
    assert (dp - re.dp).abs().max() < 1e-5 and (dv - re.dv).abs().max() < 1e-4
    assert so3.log(dR.transpose(-1, -2) @ re.dR).abs().max() < 1e-6


def test_product_scheme_close_to_tangent_and_has_exact_rotation(real_imu) -> None:
    imu, params = real_imu
    seg = imu.slice(8000, 8041)
    z = torch.zeros(1, 3, dtype=torch.float64)
    tan = preintegrate_samples([seg], z, z, params, scheme="tangent")
    prod = preintegrate_samples([seg], z, z, params, scheme="product")
    R = np.eye(3)
    for k in range(len(seg) - 1):
        w = torch.tensor(seg.gyro[k] * (seg.t_ns[k + 1] - seg.t_ns[k]) * 1e-9)
        R = R @ so3.exp(w).numpy()
    np.testing.assert_allclose(prod.dR[0].numpy(), R, atol=1e-13)
    gap = so3.log(tan.dR.transpose(-1, -2) @ prod.dR).norm().item()
    assert 1e-9 < gap < 1e-4  # different schemes, same physics
    assert (tan.dv - prod.dv).abs().max() < 1e-4
    # Covariances agree to first order (rotation chart differs by Jr(theta)).
    rel = (tan.cov - prod.cov).abs().max() / tan.cov.abs().max()
    assert rel < 0.05


@pytest.mark.parametrize("scheme", ["tangent", "product"])
def test_product_bias_jacobians_match_finite_differences(scheme: str) -> None:
    rng = np.random.default_rng(7)
    N = 25
    acc = torch.tensor(rng.normal(size=(1, N, 3)) + [0, 0, 9.81])
    gyro = torch.tensor(rng.normal(size=(1, N, 3)) * 0.8)
    dt = torch.full((1, N), 0.005, dtype=torch.float64)
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.002, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    ba = torch.tensor(rng.normal(size=(1, 3)) * 0.1)
    bg = torch.tensor(rng.normal(size=(1, 3)) * 0.01)
    pre = preintegrate(acc, gyro, dt, ba, bg, params, scheme=scheme)
    h = 1e-6
    for k in range(3):
        e = torch.zeros(1, 3, dtype=torch.float64)
        e[0, k] = h
        for which in ("acc", "gyro"):
            pa = preintegrate(acc, gyro, dt, ba + e * (which == "acc"), bg + e * (which == "gyro"),
                              params, scheme=scheme)
            pm = preintegrate(acc, gyro, dt, ba - e * (which == "acc"), bg - e * (which == "gyro"),
                              params, scheme=scheme)
            if scheme == "tangent":
                fd_r = (pa.theta - pm.theta) / (2 * h)
            else:
                fd_r = so3.log(pm.dR.transpose(-1, -2) @ pa.dR) / (2 * h)
            fd = torch.cat([fd_r, (pa.dp - pm.dp) / (2 * h), (pa.dv - pm.dv) / (2 * h)], -1)
            H = pre.H_bias_acc if which == "acc" else pre.H_bias_gyro
            np.testing.assert_allclose(H[0, :, k].numpy(), fd[0].numpy(), atol=1e-7)


@pytest.mark.parametrize("scheme", ["tangent", "product"])
def test_gradcheck_float64(scheme: str) -> None:
    rng = np.random.default_rng(1)
    B, N = 2, 3
    acc = torch.tensor(rng.normal(size=(B, N, 3)) + [0, 0, 9.81], requires_grad=True)
    gyro = torch.tensor(rng.normal(size=(B, N, 3)), requires_grad=True)
    dt = torch.full((B, N), 0.01, dtype=torch.float64)
    mask = torch.tensor([[True] * 3, [True, True, False]])
    W9 = torch.tensor(rng.normal(size=(9, 9)))  # random projections keep gradcheck fast
    W3 = torch.tensor(rng.normal(size=(3, 3)))
    ba = torch.tensor(rng.normal(size=(B, 3)) * 0.1, requires_grad=True)
    bg = torch.tensor(rng.normal(size=(B, 3)) * 0.1, requires_grad=True)
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.002, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)

    def f(a, w, b_a, b_g):  # noqa: ANN001, ANN202
        p = preintegrate(a, w, dt, b_a, b_g, params, mask=mask, scheme=scheme)
        J = torch.stack([p.J_R_bg, p.J_p_ba, p.J_p_bg, p.J_v_ba, p.J_v_bg], 1)
        return (p.dR, p.dp, p.dv, (p.cov * W9).sum((-1, -2)) * 1e4, (J * W3).sum((-1, -2)))

    assert torch.autograd.gradcheck(f, (acc, gyro, ba, bg), eps=1e-6, atol=1e-6,
                                    fast_mode=True)


def test_padding_mask_equals_unpadded() -> None:
    rng = np.random.default_rng(2)
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.002, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    t = np.cumsum(rng.uniform(0.004, 0.006, size=12)).astype(np.float64)
    t_ns = np.round(t * 1e9).astype(np.int64)
    full = ImuSamples(t_ns, rng.normal(size=(12, 3)), rng.normal(size=(12, 3)) + [0, 0, 9.81])
    short = full.slice(0, 5)
    acc, gyro, dt, mask = intervals_from_samples([full, short])
    assert acc.shape == (2, 11, 3) and mask.sum(1).tolist() == [11, 4]
    np.testing.assert_allclose(dt[0].numpy(), np.diff(t_ns) * 1e-9)
    z = torch.zeros(2, 3, dtype=torch.float64)
    both = preintegrate(acc, gyro, dt, z, z, params, mask=mask)
    alone = preintegrate_samples([short], z[:1], z[:1], params)
    for name in ("dt", "dR", "dp", "dv", "cov", "J_R_bg", "J_p_bg", "J_v_ba"):
        torch.testing.assert_close(getattr(both, name)[1], getattr(alone, name)[0], rtol=0,
                                   atol=1e-15)
    # A single sample (first frame) is an empty interval: identity, zero covariance.
    empty = preintegrate_samples([full.slice(0, 1)], z[:1], z[:1], params)
    assert empty.dt.item() == 0 and torch.equal(empty.dR[0], torch.eye(3, dtype=torch.float64))
    assert empty.cov.abs().max() == 0


def test_merge_reintegrates_raw_samples(real_imu) -> None:
    imu, params = real_imu
    t0 = int(imu.t_ns[3000]) + 1_234_567
    t1, t2 = t0 + 100_000_000, t0 + 250_000_000
    a, b = imu_between(imu, t0, t1), imu_between(imu, t1, t2)
    merged = merge_samples(a, b)
    direct = imu_between(imu, t0, t2)
    # The merged interval keeps the (interpolated) sample at the removed keyframe's time t1.
    np.testing.assert_array_equal(merged.t_ns, np.union1d(direct.t_ns, [t1]))
    assert len(merged) == len(a) + len(b) - 1
    z = torch.zeros(1, 3, dtype=torch.float64)
    pm = preintegrate_samples([merged], z, z, params)
    pim = _gtsam_pim(merged, np.zeros(3), np.zeros(3), params)
    np.testing.assert_allclose(pm.vector[0].numpy(), pim.preintegrated(), atol=1e-9)
    assert abs(pm.dt.item() - 0.25) < 1e-12
    # Re-preintegrating differs from composing nothing but the hold at t1 from cutting afresh.
    pd = preintegrate_samples([direct], z, z, params)
    diff = (pm.vector - pd.vector).abs()[0]
    assert diff[:3].max() < 1e-4 and diff[3:].max() < 2e-2 and diff.max() > 0
    with pytest.raises(ValueError, match="not consecutive"):
        merge_samples(b, a)


def test_bad_inputs_raise() -> None:
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.002, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    z3 = torch.zeros(1, 3, dtype=torch.float64)
    acc = torch.zeros(1, 2, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="dt > 0"):
        preintegrate(acc, acc, torch.tensor([[0.01, 0.0]]), z3, z3, params)
    with pytest.raises(ValueError, match="scheme"):
        preintegrate(acc, acc, torch.full((1, 2), 0.01), z3, z3, params, scheme="euler")
    with pytest.raises(ValueError, match="dt must be"):
        preintegrate(acc, acc, torch.full((1, 3), 0.01), z3, z3, params)
    with pytest.raises(ConfigError, match="acc_noise_density"):
        ImuNoise(acc_noise_density=0.0, gyro_noise_density=0.002, acc_random_walk=0.003,
                 gyro_random_walk=2e-5)
    with pytest.raises(ValueError):
        intervals_from_samples([])


@settings(max_examples=25, deadline=None)
@given(st.sampled_from([1e-9, 1e-6, 3e-3, 9.9e-3, 1.01e-2, 0.3, 1.5, 2.8]),
       st.integers(0, 10_000))
def test_dexp_jacobian_is_the_exact_derivative(angle: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    theta = torch.tensor(axis / np.linalg.norm(axis) * angle)[None]
    c = torch.tensor(rng.normal(size=3))[None]
    J = _dexp_apply_jacobian(theta, c)[0]
    auto = torch.autograd.functional.jacobian(
        lambda t: (so3.right_jacobian(t[None]) @ c[..., None])[0, :, 0], theta[0])
    # (the autograd reference itself loses ~1e-12 to cancellation in closed-form Jr at 1e-3 rad)
    torch.testing.assert_close(J, auto, rtol=0, atol=1e-10)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.5, 4.0))
def test_matches_gtsam_on_fast_synthetic_rotation(seed: int, rate: float) -> None:
    """Far outside EuRoC's regime: angles of several radians within one interval."""
    rng = np.random.default_rng(seed)
    n = 60
    axis = rng.normal(size=3)
    gyro = axis / np.linalg.norm(axis) * rate + rng.normal(size=(n, 3)) * 0.5
    acc = rng.normal(size=(n, 3)) * 2 + [0, 0, 9.81]
    t_ns = np.cumsum(rng.integers(4_000_000, 6_000_000, size=n + 1)).astype(np.int64)
    seg = ImuSamples(t_ns, np.vstack([gyro, gyro[-1:]]), np.vstack([acc, acc[-1:]]))
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.0017, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    ba, bg = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.05
    pre = preintegrate_samples([seg], torch.tensor(ba)[None], torch.tensor(bg)[None], params)
    pim = _gtsam_pim(seg, ba, bg, params)
    np.testing.assert_allclose(pre.vector[0].numpy(), pim.preintegrated(), rtol=0, atol=1e-9)
    C = pim.preintMeasCov()
    assert np.abs(pre.cov[0].numpy() - C).max() <= 1e-9 * np.abs(C).max()
    H = _gtsam_bias_jacobians(pim)
    np.testing.assert_allclose(pre.H_bias_gyro[0].numpy(), H[:, 3:], atol=1e-9)
    np.testing.assert_allclose(pre.H_bias_acc[0].numpy(), H[:, :3], atol=1e-9)
