"""bfloat16 correlation kernel: the torch reference on bfloat16-rounded inputs, rounded to
bfloat16; both code paths, border windows, threads, the out buffer and bad input."""

from __future__ import annotations

import pytest
import torch
from helpers.correlation import correlation_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from avio import _cpp
from avio.learning.correspondence import (
    bf16_correlation_available,
    correlation,
    correlation_bf16,
    pair_words,
)

if not hasattr(_cpp, "correlation_bf16"):
    pytest.skip("avio._cpp was built without correlation_bf16: rebuild it",
                allow_module_level=True)


def _bf(t: torch.Tensor) -> torch.Tensor:
    return t.to(torch.bfloat16).float()


def _run(gmap, pyr, ep, ed, coords, radius, patch_radius, simd=True, threads=1):
    out = _cpp.correlation_bf16(pair_words(gmap, 1).numpy(),
                                [pair_words(p, 1).numpy() for p in pyr], ep.numpy(), ed.numpy(),
                                coords.numpy(), radius, patch_radius, threads, simd)
    return torch.from_numpy(out).view(torch.bfloat16)


def _assert_matches_reference(gmap, pyr, ep, ed, coords, radius, patch_radius, **kw):
    """Within one bfloat16 rounding step of the float32 reference on the rounded inputs (the
    sums differ only in float32 summation order)."""
    ref = correlation(_bf(gmap), [_bf(p) for p in pyr], ep, ed, coords, radius, patch_radius,
                      backend="torch")
    out = _run(gmap, pyr, ep, ed, coords, radius, patch_radius, **kw).float()
    assert out.shape == ref.shape
    # one bfloat16 ulp at the value's scale (2^-8 relative), plus the float32 summation noise
    torch.testing.assert_close(out, ref, rtol=2 ** -7, atol=1e-5)
    return out, ref


def test_pair_words_layout() -> None:
    t = torch.tensor([1.0, 2.0, 3.0, -4.0]).view(1, 4, 1, 1)
    w = pair_words(t, 1)
    assert w.shape == (1, 2, 1, 1) and w.dtype == torch.int32
    halves = w.view(torch.bfloat16).view(1, 2, 1, 1, 2)  # little-endian: low half first
    assert halves.flatten().float().tolist() == [1.0, 2.0, 3.0, -4.0]
    with pytest.raises(Exception, match="even channel count"):
        pair_words(torch.zeros(1, 3, 2, 2), 1)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), radius=st.integers(0, 4), patch_radius=st.integers(0, 2),
       levels=st.integers(1, 3), c=st.sampled_from([2, 6, 16, 34]),
       h=st.integers(4, 22), w=st.integers(4, 22), n_edges=st.integers(0, 40))
def test_bf16_matches_reference_random(seed, radius, patch_radius, levels, c, h, w,
                                       n_edges) -> None:
    k = (2 * patch_radius + 1) ** 2
    margin = 2.0 * (radius + patch_radius) + 4
    args = correlation_problem(seed, 3, c, h, w, 5, n_edges, levels, k, margin)
    out, _ = _assert_matches_reference(*args, radius, patch_radius)
    assert out.shape == (n_edges, levels * k * (2 * radius + 1) ** 2)


@pytest.mark.parametrize("patch_radius", [0, 1, 2])
@pytest.mark.parametrize("c", [6, 16, 64])
def test_bf16_radius3_both_paths(patch_radius: int, c: int) -> None:
    # radius 3 takes the vector kernel where the CPU has AVX-512 BF16 (pair blocks of 8:
    # c = 6 ends mid-block); simd=False the plain loops; both give the reference
    args = correlation_problem(5 + c, 3, c, 18, 25, 6, 60, 2, (2 * patch_radius + 1) ** 2, 10.0)
    vec, _ = _assert_matches_reference(*args, 3, patch_radius, simd=True)
    plain, _ = _assert_matches_reference(*args, 3, patch_radius, simd=False)
    # the same sums in another order: at most one rounding step apart, almost always equal
    assert (vec == plain).float().mean() > 0.99


def test_bf16_threads_agree_and_nan_centre() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(3, 4, 16, 30, 40, 20, 500, 2, 9, 6.0)
    coords[7] = float("nan")
    one = _run(gmap, pyr, ep, ed, coords, 3, 1, threads=1)
    two = _run(gmap, pyr, ep, ed, coords, 3, 1, threads=2)
    assert torch.equal(one.view(torch.int16), two.view(torch.int16))
    assert torch.isnan(one[7].float()).all() and torch.isfinite(one[8].float()).all()


def test_bf16_writes_into_out_rows() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(4, 3, 16, 20, 24, 8, 50, 2, 9, 3.0)
    out = torch.full((64, 2 * 9 * 49), 7.0, dtype=torch.bfloat16)
    got = correlation_bf16(pair_words(gmap, 1), [pair_words(p, 1) for p in pyr], ep, ed,
                           coords, out=out)
    assert got.data_ptr() == out.data_ptr() and got.shape == (50, 2 * 9 * 49)
    assert torch.equal(got.view(torch.int16), _run(gmap, pyr, ep, ed, coords, 3, 1)
                       .view(torch.int16))
    assert (out[50:].float() == 7.0).all()  # rows past E untouched


def test_bf16_rejects_bad_input() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(5, 3, 16, 20, 24, 8, 10, 2, 9, 3.0)
    gw, pw = pair_words(gmap, 1).numpy(), [pair_words(p, 1).numpy() for p in pyr]
    with pytest.raises(IndexError, match="edge_dst"):
        _cpp.correlation_bf16(gw, pw, ep.numpy(), (ed + 3).numpy(), coords.numpy())
    with pytest.raises(ValueError, match="channel counts differ"):
        _cpp.correlation_bf16(gw[:, :4].copy(), pw, ep.numpy(), ed.numpy(), coords.numpy())
    with pytest.raises(ValueError, match="out must be"):
        _cpp.correlation_bf16(gw, pw, ep.numpy(), ed.numpy(), coords.numpy(), 3, 1, 1, True,
                              torch.zeros(4, 10, dtype=torch.int16).numpy())


def test_availability_follows_the_cpu() -> None:
    assert bf16_correlation_available() == bool(_cpp.correlation_bf16_native())
