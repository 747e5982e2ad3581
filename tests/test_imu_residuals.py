"""IMU residual (GTSAM chart), its covariance, and the paper's IMU loss (Eq. 15-18)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.types import ImuNoise, ImuSamples
from avio.factors.imu import pim_from_samples
from avio.geometry import so3
from avio.imu.preintegration import preintegrate, preintegrate_samples
from avio.imu.residuals import imu_loss, imu_loss_terms, imu_residual, residual_covariance

PARAMS = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.0017, acc_random_walk=0.003,
                  gyro_random_walk=2e-5)
G = PARAMS.gravity_vector


def _samples(seed: int, n: int = 21) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t_ns = (np.arange(n) * 5_000_000 + 10**18).astype(np.int64)
    return ImuSamples(t_ns, rng.normal(size=(n, 3)) * 0.7, rng.normal(size=(n, 3)) + [0, 0, 9.81])


def _predicted_state_j(pre, R_i, p_i, v_i):  # noqa: ANN001, ANN202
    T = pre.dt[:, None]
    g = torch.tensor(G, dtype=torch.float64)
    R_j = R_i @ pre.dR
    p_j = p_i + v_i * T + 0.5 * g * T * T + (R_i @ pre.dp[..., None])[..., 0]
    v_j = v_i + g * T + (R_i @ pre.dv[..., None])[..., 0]
    return R_j, p_j, v_j


@pytest.mark.parametrize("scheme", ["tangent", "product"])
def test_residual_vanishes_on_the_predicted_state(scheme: str) -> None:
    rng = np.random.default_rng(0)
    seg = [_samples(1), _samples(2, 9)]
    ba = torch.tensor(rng.normal(size=(2, 3)) * 0.1)
    bg = torch.tensor(rng.normal(size=(2, 3)) * 0.01)
    pre = preintegrate_samples(seg, ba, bg, PARAMS, scheme=scheme)
    R_i = so3.exp(torch.tensor(rng.normal(size=(2, 3))))
    p_i, v_i = torch.tensor(rng.normal(size=(2, 3))), torch.tensor(rng.normal(size=(2, 3)))
    R_j, p_j, v_j = _predicted_state_j(pre, R_i, p_i, v_i)
    r = imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, pre, ba, bg, G)
    assert r.abs().max() < 1e-12
    assert imu_loss(R_i, p_i, v_i, R_j, p_j, v_j, pre, G) < 1e-24
    # A bias away from the integration bias moves the prediction (first-order correction).
    r2 = imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, pre, ba + 0.05, bg, G)
    assert r2[:, 3:].abs().max() > 1e-4 and r2[:, :3].abs().max() < 1e-12


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_paper_loss_terms_are_the_residual_in_frame_i(seed: int) -> None:
    """Eq. 16-18 and GTSAM's error differ only by frame and sign: same norms, L_R = -r_rot."""
    rng = np.random.default_rng(seed)
    z = torch.zeros(1, 3, dtype=torch.float64)
    pre = preintegrate_samples([_samples(seed % 97)], z, z, PARAMS)
    R_i, R_j = (so3.exp(torch.tensor(rng.normal(size=(1, 3)))) for _ in range(2))
    p_i, v_i, p_j, v_j = (torch.tensor(rng.normal(size=(1, 3))) for _ in range(4))
    r = imu_residual(R_i, p_i, v_i, R_j, p_j, v_j, pre, z, z, G)
    L_p, L_v, L_R = imu_loss_terms(R_i, p_i, v_i, R_j, p_j, v_j, pre, G)
    torch.testing.assert_close(L_R, -r[:, :3], rtol=0, atol=1e-12)
    torch.testing.assert_close(L_p.norm(dim=-1), r[:, 3:6].norm(dim=-1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(L_v.norm(dim=-1), r[:, 6:9].norm(dim=-1), rtol=1e-12, atol=1e-12)
    loss = imu_loss(R_i, p_i, v_i, R_j, p_j, v_j, pre, G)
    torch.testing.assert_close(loss, (r * r).sum(), rtol=1e-12, atol=0)


def test_residual_covariance_is_the_factor_noise_model() -> None:
    for seed, n in [(3, 2), (4, 21), (5, 41)]:
        seg = _samples(seed, n)
        ba, bg = np.array([0.1, -0.05, 0.02]), np.array([0.01, 0.0, -0.02])
        pre = preintegrate_samples([seg], torch.tensor(ba)[None], torch.tensor(bg)[None], PARAMS)
        pim = pim_from_samples(seg, ba, bg, PARAMS)
        C = residual_covariance(pre)[0].numpy()
        np.testing.assert_allclose(C, pim.residualCovariance(), rtol=0,
                                   atol=1e-12 * np.abs(C).max())
        X = gtsam.symbol
        f = gtsam.ImuFactor(X("x", 0), X("v", 0), X("x", 1), X("v", 1), X("b", 0), pim)
        np.testing.assert_allclose(C, f.noiseModel().covariance(), rtol=0,
                                   atol=1e-9 * np.abs(C).max())
        assert np.all(np.linalg.eigvalsh(C) > 0)


def test_imu_loss_backpropagates_to_the_bias_and_respects_mask() -> None:
    rng = np.random.default_rng(9)
    B, N = 3, 20
    acc = torch.tensor(rng.normal(size=(B, N, 3)) + [0, 0, 9.81])
    gyro = torch.tensor(rng.normal(size=(B, N, 3)) * 0.3)
    dt = torch.full((B, N), 0.005, dtype=torch.float64)
    true_ba = torch.tensor([[0.2, -0.1, 0.3]] * B, dtype=torch.float64)
    true_bg = torch.tensor([[0.01, 0.02, -0.01]] * B, dtype=torch.float64)
    truth = preintegrate(acc, gyro, dt, true_ba, true_bg, PARAMS)
    R_i = so3.exp(torch.tensor(rng.normal(size=(B, 3))))
    p_i, v_i = torch.tensor(rng.normal(size=(B, 3))), torch.tensor(rng.normal(size=(B, 3)))
    R_j, p_j, v_j = _predicted_state_j(truth, R_i, p_i, v_i)
    ba = torch.zeros(B, 3, dtype=torch.float64, requires_grad=True)
    bg = torch.zeros(B, 3, dtype=torch.float64, requires_grad=True)
    pre = preintegrate(acc, gyro, dt, ba, bg, PARAMS)
    loss = imu_loss(R_i, p_i, v_i, R_j, p_j, v_j, pre, G)
    loss.backward()
    assert loss > 0
    # The gradient points towards the true bias (descent direction reduces the loss).
    with torch.no_grad():
        step = 1e-2 / max(ba.grad.norm(), bg.grad.norm())
        pre2 = preintegrate(acc, gyro, dt, ba - step * ba.grad, bg - step * bg.grad, PARAMS)
        assert imu_loss(R_i, p_i, v_i, R_j, p_j, v_j, pre2, G) < loss
        mask = torch.tensor([True, False, False])
        masked = imu_loss(R_i, p_i, v_i, R_j, p_j, v_j, pre, G, mask=mask)
        first = imu_loss(R_i[:1], p_i[:1], v_i[:1], R_j[:1], p_j[:1], v_j[:1],
                         preintegrate(acc[:1], gyro[:1], dt[:1], ba[:1], bg[:1], PARAMS), G)
        torch.testing.assert_close(masked, first)
