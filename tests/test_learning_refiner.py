"""The learned photometric refiner: LK finds a sub-pixel shift the network target missed, the
blend is the identity when closed and the refinement when open, gradients reach its five
parameters, L2-SP pulls them back, and its files round-trip or fail with the file named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from avio.errors import WeightsError
from avio.learning.online import LearningConfig, OnlineLearner
from avio.learning.refiner import FEATURES, PhotometricRefiner

SHIFT = np.array([1.3, -0.7])


def _pair() -> dict[int, np.ndarray]:
    rng = np.random.default_rng(1)
    t = cv2.resize(rng.random((24, 32)).astype(np.float32), (160, 120),
                   interpolation=cv2.INTER_CUBIC)
    src = np.clip(cv2.GaussianBlur(t, (0, 0), 1.5) * 255, 0, 255).astype(np.uint8)
    m = np.float32([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]]])
    return {0: src, 1: cv2.warpAffine(src, m, (160, 120), flags=cv2.INTER_LINEAR)}


def _edges() -> tuple:
    uu, vv = np.meshgrid(np.linspace(40, 120, 5), np.linspace(35, 85, 4))
    uv0 = np.stack([uu.ravel(), vv.ravel()], -1)
    n = len(uv0)
    target = uv0 + SHIFT + np.array([0.6, 0.4])  # the network's target, 0.7 px off
    return np.zeros(n, np.int64), np.ones(n, np.int64), uv0, target, np.full((n, 2), 0.8)


def test_lk_features_find_the_true_shift() -> None:
    src, dst, uv0, target, conf = _edges()
    refined, feats, ok = PhotometricRefiner().features(_pair(), src, dst, uv0, target, conf)
    assert bool(ok.all()) and feats.shape == (len(uv0), len(FEATURES))
    assert np.abs(refined - (uv0 + SHIFT)).max() < 0.1
    assert np.isfinite(feats).all() and float(feats[:, 3].min()) == pytest.approx(0.8)


def test_the_blend_is_the_identity_closed_the_refinement_open_and_learns() -> None:
    src, dst, uv0, target, conf = _edges()
    ref = PhotometricRefiner()
    refined, feats, ok = (torch.from_numpy(a) for a in ref.features(_pair(), src, dst, uv0,
                                                                     target, conf))
    feats = feats.float()
    tgt = torch.as_tensor(target)
    with torch.no_grad():
        ref.bias.fill_(-40.0)
        assert torch.allclose(ref(tgt, refined, feats, ok), tgt)
        ref.bias.fill_(40.0)
        assert torch.allclose(ref(tgt, refined, feats, ok), refined)
        assert torch.equal(ref(tgt, refined, feats, torch.zeros_like(ok)), tgt)  # unusable
        ref.bias.fill_(-3.0)
    truth = torch.as_tensor(uv0 + SHIFT)
    loss = ((ref(tgt, refined, feats, ok) - truth) ** 2).sum()
    loss.backward()
    assert float(ref.bias.grad) < 0 and ref.weight.grad is not None  # opening it helps


def test_l2sp_pulls_the_refiner_back_to_where_learning_began() -> None:
    ref = PhotometricRefiner()
    cfg = LearningConfig(visual_params="refiner", visual_every=1, visual_lr=0.1,
                         l2sp_visual=1.0)
    learner = OnlineLearner(ref, None, config=cfg)
    learner.start(("visual",))
    with torch.no_grad():
        ref.bias.fill_(0.0)  # three from the start (-3)
    for _ in range(5):  # a loss with no gradient of its own: only the anchor moves it
        learner.visual.learn(0.0 * (ref.bias + ref.weight.sum()), 1, [])
    assert -3.0 < float(ref.bias.detach()) < -0.3
    off = LearningConfig(visual_params="refiner", visual_every=1, visual_lr=0.1)
    ref2 = PhotometricRefiner()
    learner2 = OnlineLearner(ref2, None, config=off)
    with torch.no_grad():
        ref2.bias.fill_(0.0)
    learner2.visual.learn(0.0 * ref2.bias, 1, [])
    assert float(ref2.bias.detach()) == 0.0  # without L2-SP nothing pulls


def test_refiner_files_round_trip_and_bad_files_are_named(tmp_path: Path) -> None:
    ref = PhotometricRefiner(window=15)
    with torch.no_grad():
        ref.weight.copy_(torch.tensor([0.1, -0.2, 0.3, 0.4]))
    ref.save(tmp_path / "r.safetensors")
    back = PhotometricRefiner.load(tmp_path / "r.safetensors")
    assert back.window == 15 and torch.equal(back.weight, ref.weight)
    with pytest.raises(WeightsError, match="missing.safetensors"):
        PhotometricRefiner.load(tmp_path / "missing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"junk")
    (tmp_path / "bad.safetensors.json").write_text('{"format": "other"}')
    with pytest.raises(WeightsError, match="bad.safetensors.json"):
        PhotometricRefiner.load(tmp_path / "bad.safetensors")
