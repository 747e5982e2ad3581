"""Bias GRU: untrained = random-walk mean, padding, learning, save/load with clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError, WeightsError
from avio.imu.preintegration import preintegrate
from avio.imu.residuals import imu_loss
from avio.learning.bias_net import BiasNet, BiasNormalization

torch.set_num_threads(1)


def _batch(seed: int = 0, B: int = 4, N: int = 10):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    acc = torch.tensor(rng.normal(size=(B, N, 3)) + [9.81, 0, 0], dtype=torch.float32)
    gyro = torch.tensor(rng.normal(size=(B, N, 3)) * 0.3, dtype=torch.float32)
    ba = torch.tensor(rng.normal(size=(B, 3)) * 0.1, dtype=torch.float32)
    bg = torch.tensor(rng.normal(size=(B, 3)) * 0.01, dtype=torch.float32)
    return acc, gyro, ba, bg


def test_untrained_network_predicts_previous_bias() -> None:
    torch.manual_seed(0)
    net = BiasNet(hidden=16)
    acc, gyro, ba, bg = _batch()
    pa, pg = net(acc, gyro, None, ba, bg)
    torch.testing.assert_close(pa, ba, rtol=0, atol=0)
    torch.testing.assert_close(pg, bg, rtol=0, atol=0)
    # ... but it is not a constant: the output layer does get a gradient.
    (pa.sum() + pg.sum()).backward()
    assert net.head.weight.grad.abs().max() > 0


def test_padding_mask_gives_the_unpadded_prediction() -> None:
    torch.manual_seed(1)
    net = BiasNet(hidden=16)
    torch.nn.init.normal_(net.head.weight, std=0.3)
    acc, gyro, ba, bg = _batch(B=3, N=8)
    mask = torch.ones(3, 8, dtype=torch.bool)
    mask[1, 5:] = False
    mask[2, :] = False
    pa, pg = net(acc, gyro, mask, ba, bg)
    pa1, pg1 = net(acc[1:2, :5], gyro[1:2, :5], None, ba[1:2], bg[1:2])
    torch.testing.assert_close(pa[1], pa1[0], rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(pg[1], pg1[0], rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(pa[2], ba[2], rtol=0, atol=0)  # empty interval: no change
    assert (pa[0] - ba[0]).abs().max() > 0  # a trained head does move the bias


@pytest.mark.slow
def test_learns_a_constant_bias_through_the_imu_loss() -> None:
    """Online steps on the IMU loss pull the prediction towards the true bias."""
    torch.manual_seed(2)
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.0017, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    rng = np.random.default_rng(3)
    B, N = 8, 20
    acc = torch.tensor(rng.normal(size=(B, N, 3)) + [9.81, 0, 0])
    gyro = torch.tensor(rng.normal(size=(B, N, 3)) * 0.3)
    dt = torch.full((B, N), 0.005, dtype=torch.float64)
    true_ba = torch.tensor([[0.15, -0.1, 0.2]] * B, dtype=torch.float64)
    true_bg = torch.tensor([[0.02, -0.01, 0.015]] * B, dtype=torch.float64)
    truth = preintegrate(acc, gyro, dt, true_ba, true_bg, params)
    eye = torch.eye(3, dtype=torch.float64).expand(B, 3, 3)
    z = torch.zeros(B, 3, dtype=torch.float64)
    g = torch.tensor(params.gravity_vector, dtype=torch.float64)
    T = truth.dt[:, None]
    R_j, p_j, v_j = truth.dR, 0.5 * g * T * T + truth.dp, g * T + truth.dv
    # Learning from zero needs corrections as large as the bias itself.
    net = BiasNet(hidden=16, norm=BiasNormalization(correction_gyro_scale=(0.01, 0.01, 0.01)))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    errs = []
    for _ in range(60):
        ba, bg = net(acc.float(), gyro.float(), None, z.float(), z.float())
        pre = preintegrate(acc, gyro, dt, ba.double(), bg.double(), params)
        loss = imu_loss(eye, z, z, R_j, p_j, v_j, pre, params.gravity_vector)
        errs.append(((ba.double() - true_ba).norm() + 10 * (bg.double() - true_bg).norm()).item())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert errs[-1] < 0.3 * errs[0]


def test_save_load_round_trip_and_errors(tmp_path) -> None:
    torch.manual_seed(4)
    imu = ImuSamples(np.arange(50, dtype=np.int64), np.random.default_rng(0).normal(size=(50, 3)),
                     np.random.default_rng(1).normal(size=(50, 3)) + [9.8, 0, 0])
    norm = BiasNormalization.from_samples(imu, bias_acc_scale=(0.2, 0.2, 0.2))
    net = BiasNet(hidden=12, norm=norm)
    torch.nn.init.normal_(net.head.weight, std=0.1)
    path = tmp_path / "w" / "bias.safetensors"
    net.save(path)
    assert path.is_file() and path.with_name("bias.safetensors.json").is_file()
    net2 = BiasNet.load(path)
    assert net2.norm == norm and net2.hidden == 12
    acc, gyro, ba, bg = _batch()
    torch.testing.assert_close(net(acc, gyro, None, ba, bg), net2(acc, gyro, None, ba, bg))
    assert not list(path.parent.glob("*.tmp"))

    with pytest.raises(WeightsError, match="not found"):
        BiasNet.load(tmp_path / "missing.safetensors")
    BiasNet(hidden=8).save(tmp_path / "small.safetensors")
    (tmp_path / "small.safetensors.json").write_text(
        (path.with_name("bias.safetensors.json")).read_text())  # meta says hidden=12
    with pytest.raises(WeightsError, match="shape"):
        BiasNet.load(tmp_path / "small.safetensors")
    (tmp_path / "small.safetensors.json").write_text("{not json")
    with pytest.raises(WeightsError, match="JSON"):
        BiasNet.load(tmp_path / "small.safetensors")
    path.write_bytes(b"garbage")
    with pytest.raises(WeightsError, match="safetensors"):
        BiasNet.load(path)
    with pytest.raises(ConfigError, match="positive"):
        BiasNormalization(acc_std=(1.0, 0.0, 1.0))
