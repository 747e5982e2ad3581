"""Patch sampling: bilinear reads equal the hand formula, gradients flow, centre selection rules."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.errors import ConfigError, SamplingError
from avio.learning.patchify import (
    bilinear_sample,
    gradient_score,
    patch_offsets,
    sample_patches,
    select_centers,
)


def _manual_bilinear(img: torch.Tensor, u: float, v: float) -> torch.Tensor:
    u0, v0 = int(u // 1), int(v // 1)
    a, b = u - u0, v - v0
    return ((1 - a) * (1 - b) * img[:, v0, u0] + a * (1 - b) * img[:, v0, u0 + 1]
            + (1 - a) * b * img[:, v0 + 1, u0] + a * b * img[:, v0 + 1, u0 + 1])


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 10.98), st.floats(0.0, 6.98), st.integers(0, 2))
def test_bilinear_matches_formula(u: float, v: float, f: int) -> None:
    g = torch.Generator().manual_seed(0)
    fmap = torch.randn(3, 4, 8, 12, generator=g, dtype=torch.float64)
    uv = torch.tensor([[[u, v], [1.0, 2.0]]], dtype=torch.float64)
    out = bilinear_sample(fmap, torch.tensor([f]), uv)
    torch.testing.assert_close(out[0, :, 0], _manual_bilinear(fmap[f], u, v))
    torch.testing.assert_close(out[0, :, 1], fmap[f, :, 2, 1])


def test_mixed_frames_keep_their_order_and_outside_reads_zero() -> None:
    fmap = torch.arange(2 * 1 * 4 * 5, dtype=torch.float64).view(2, 1, 4, 5)
    frame = torch.tensor([1, 0, 1, 0])
    uv = torch.tensor([[[0.0, 0.0]], [[4.0, 3.0]], [[2.0, 1.0]], [[50.0, 50.0]]],
                      dtype=torch.float64)
    out = bilinear_sample(fmap, frame, uv)[:, 0, 0]
    torch.testing.assert_close(out, torch.tensor([20.0, 19.0, 27.0, 0.0], dtype=torch.float64))


def test_sampling_is_differentiable() -> None:
    g = torch.Generator().manual_seed(1)
    fmap = torch.randn(2, 3, 6, 7, generator=g, dtype=torch.float64, requires_grad=True)
    centers = torch.tensor([[2.3, 2.6], [3.7, 1.4]], dtype=torch.float64, requires_grad=True)
    frame = torch.tensor([0, 1])
    assert torch.autograd.gradcheck(lambda f, c: sample_patches(f, frame, c, 1), (fmap, centers))


def test_patch_offsets_row_major() -> None:
    o = patch_offsets(1)
    assert o.shape == (9, 2)
    assert o[0].tolist() == [-1, -1] and o[1].tolist() == [0, -1] and o[8].tolist() == [1, 1]


def test_gradient_mode_prefers_texture_and_respects_mask() -> None:
    img = torch.zeros(1, 1, 64, 64)
    img[..., :, 32:] = torch.rand(1, 1, 64, 32, generator=torch.Generator().manual_seed(2))
    score = gradient_score(img)[0]
    assert score.shape == (16, 16)
    c = select_centers(score, 20, "gradient", torch.Generator().manual_seed(3))
    assert bool((c[:, 0] >= 8).all())  # textured right half only (feature col 8 = pixel 32)
    valid = torch.zeros(16, 16, dtype=torch.bool)
    valid[4:8, 4:8] = True
    c = select_centers(score, 10, "random", torch.Generator().manual_seed(3), valid)
    assert bool(((c >= 4) & (c < 8)).all())
    assert len({tuple(x) for x in c.tolist()}) == 10  # distinct
    with pytest.raises(SamplingError, match="admissible"):
        select_centers(score, 17, "random", None, valid)
    with pytest.raises(ConfigError, match="mode"):
        select_centers(score, 2, "corners")


def test_selection_is_reproducible() -> None:
    score = torch.rand(20, 30, generator=torch.Generator().manual_seed(4))
    a = select_centers(score, 12, "gradient", torch.Generator().manual_seed(9))
    b = select_centers(score, 12, "gradient", torch.Generator().manual_seed(9))
    assert torch.equal(a, b)
