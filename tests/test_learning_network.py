"""Encoder shapes, the two presets, and the whole network's patch/edge plumbing."""

from __future__ import annotations

import pytest
import torch

from avio.errors import ConfigError
from avio.learning.encoder import FeatureEncoder
from avio.learning.frontend_net import PRESETS, FrontendConfig, FrontendNet, preset


def test_encoder_quarter_resolution_and_size_checks() -> None:
    enc = FeatureEncoder(24, 8, "instance")
    out = enc(torch.randn(2, 1, 48, 64))
    assert out.shape == (2, 24, 12, 16)
    with pytest.raises(ConfigError, match="divisible"):
        enc(torch.randn(1, 1, 50, 64))
    with pytest.raises(ValueError, match="B,1,H,W"):
        enc(torch.randn(1, 3, 48, 64))


def test_presets_match_the_documented_sizes() -> None:
    cpu, paper = preset("cpu"), preset("paper")
    assert (cpu.input_width, cpu.input_height, cpu.encoder_width) == (376, 240, 16)
    assert (cpu.match_dim, cpu.context_dim, cpu.patches_per_frame) == (64, 128, 48)
    assert (paper.encoder_width, paper.match_dim, paper.context_dim) == (32, 128, 384)
    assert cpu.corr_dim == 2 * 9 * 49
    n_cpu = sum(p.numel() for p in FrontendNet(cpu).parameters())
    n_paper = sum(p.numel() for p in FrontendNet(paper).parameters())
    assert 4 * n_cpu < 20e6 and n_paper > 2 * n_cpu  # shipped file stays under 20 MB
    assert FrontendConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(ConfigError):
        preset("gpu")
    with pytest.raises(ConfigError):
        FrontendConfig.from_dict({**cpu.to_dict(), "extra": 1})
    assert set(PRESETS) == {"cpu", "paper"}


def test_network_end_to_end_shapes_and_gradients() -> None:
    torch.manual_seed(0)
    cfg = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 4, 100)
    net = FrontendNet(cfg)
    feats = net.encode(torch.randint(0, 255, (3, 48, 64), dtype=torch.uint8))
    assert [p.shape[-2:] for p in feats.pyramid] == [(12, 16), (6, 8)]
    frame = torch.tensor([0, 0, 1, 2])
    centers = torch.tensor([[3.0, 4.0], [8.0, 6.0], [5.0, 5.0], [10.0, 7.0]])
    gmap, ctx = net.patch_features(feats, frame, centers)
    assert gmap.shape == (4, 16, 9) and ctx.shape == (4, 24)
    ep = torch.tensor([0, 0, 1, 2, 3])
    ed = torch.tensor([1, 2, 2, 0, 1])
    coords = centers[ep] + 0.5
    delta, conf = net.predict(feats, gmap, ctx, frame, ep, ed, coords)
    assert delta.shape == (5, 2) and conf.shape == (5, 2)
    (delta.sum() + conf.sum()).backward()
    assert net.fnet.stem[0].weight.grad is not None
    assert float(net.fnet.stem[0].weight.grad.abs().sum()) > 0
