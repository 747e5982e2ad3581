"""C++ correlation kernel: equals the torch reference, and ``correlation`` dispatches correctly."""

from __future__ import annotations

import math

import pytest
import torch
from helpers.correlation import correlation_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from avio import _cpp
from avio.errors import ConfigError
from avio.learning import correspondence
from avio.learning.correspondence import correlation


def _assert_same(gmap, pyr, ep, ed, coords, radius: int, patch_radius: int) -> torch.Tensor:
    with torch.no_grad():
        ref = correlation(gmap, pyr, ep, ed, coords, radius, patch_radius, backend="torch")
        out = correlation(gmap, pyr, ep, ed, coords, radius, patch_radius, backend="cpp")
    assert out.dtype == torch.float32 and out.shape == ref.shape
    # values are O(1) (unit-variance dot products / sqrt(C)): 1e-5 relative to that scale
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), radius=st.integers(0, 4), patch_radius=st.integers(0, 2),
       levels=st.integers(1, 3), c=st.sampled_from([1, 5, 16, 33]),
       h=st.integers(4, 22), w=st.integers(4, 22), n_edges=st.integers(0, 40))
def test_cpp_equals_torch_random(seed: int, radius: int, patch_radius: int, levels: int, c: int,
                                 h: int, w: int, n_edges: int) -> None:
    k = (2 * patch_radius + 1) ** 2
    margin = 2.0 * (radius + patch_radius) + 4.0  # also windows wholly off the map
    args = correlation_problem(seed, 3, c, h, w, 5, n_edges, levels, k, margin)
    out = _assert_same(*args, radius, patch_radius)
    assert out.shape == (n_edges, levels * k * (2 * radius + 1) ** 2)


@pytest.mark.parametrize("patch_radius", [0, 1, 2])
@pytest.mark.parametrize("c", [7, 16, 40])
def test_cpp_equals_torch_radius3_paths(patch_radius: int, c: int) -> None:
    # radius 3 takes the vectorised kernel (channel blocks of 16: c = 7, 16, 40 end mid-block)
    args = correlation_problem(11 + c, 3, c, 18, 25, 6, 60, 2, (2 * patch_radius + 1) ** 2, 10.0)
    _assert_same(*args, 3, patch_radius)


def test_cpp_equals_torch_cpu_preset_size() -> None:
    # the VIO loop's sizes: 10 frames, 64 channels, 94x60 and 47x30, 4,320 edges
    args = correlation_problem(7, 10, 64, 60, 94, 480, 4320, 2, 9, 3.0)
    out = _assert_same(*args, 3, 1)
    assert out.shape == (4320, 882)
    assert float(out.abs().max()) > 1.0  # not all padding


def test_cpp_border_and_off_map_edges() -> None:
    gmap, pyr, ep, ed, _ = correlation_problem(3, 2, 8, 12, 16, 4, 8, 2, 9, 0.0)
    coords = torch.tensor([[0.0, 0.0], [15.99, 11.99], [-0.5, 6.2], [16.5, 3.3], [7.2, -8.9],
                           [-30.0, 5.0], [5.0, 40.0], [1e20, -1e20]])
    out = _assert_same(gmap, pyr, ep, ed, coords, 3, 1)
    assert bool((out[5:] == 0).all())  # wholly outside: zero padding only
    assert bool((out[:5] != 0).any(dim=1).all())


def test_cpp_empty_edge_set() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(1, 2, 8, 10, 12, 3, 0, 2, 9, 0.0)
    out = _assert_same(gmap, pyr, ep, ed, coords, 3, 1)
    assert out.shape == (0, 882)


def test_cpp_threads_and_instruction_sets_agree() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(5, 4, 32, 20, 30, 40, 600, 2, 9, 3.0)
    arrays = (gmap.numpy(), [p.numpy() for p in pyr], ep.numpy(), ed.numpy(), coords.numpy())
    one = _cpp.correlation(*arrays, 3, 1, 1, True)
    two = _cpp.correlation(*arrays, 3, 1, 2, True)
    base = _cpp.correlation(*arrays, 3, 1, 2, False)
    assert (one == two).all()  # each edge is computed the same way by whichever thread
    torch.testing.assert_close(torch.from_numpy(base), torch.from_numpy(one), rtol=1e-5,
                               atol=1e-5)


def test_cpp_nan_centre_gives_nan_row() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(2, 2, 8, 10, 12, 3, 3, 2, 9, 0.0)
    coords[1, 0] = math.nan
    out = correlation(gmap, pyr, ep, ed, coords, backend="cpp")
    assert bool(out[1].isnan().all()) and not bool(out[[0, 2]].isnan().any())


def test_cpp_rejects_bad_input() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(4, 2, 8, 10, 12, 3, 5, 2, 9, 0.0)
    with torch.no_grad():
        with pytest.raises(IndexError, match="edge_patch"):
            correlation(gmap, pyr, ep + 3, ed, coords, backend="cpp")
        with pytest.raises(IndexError, match="edge_dst"):
            correlation(gmap, pyr, ep, ed - 2, coords, backend="cpp")
        with pytest.raises(ValueError, match="channel"):
            correlation(gmap[:, :4], pyr, ep, ed, coords, backend="cpp")
        with pytest.raises(ValueError, match="patch_radius"):
            correlation(gmap, pyr, ep, ed, coords, patch_radius=2, backend="cpp")
        with pytest.raises(ValueError, match="coords"):
            correlation(gmap, pyr, ep, ed, coords[:4], backend="cpp")


def _forbid(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    def fail(*args, **kwargs):
        raise AssertionError(f"{name} must not be called")

    monkeypatch.setattr(correspondence, name, fail)


def test_auto_uses_cpp_without_autograd(monkeypatch: pytest.MonkeyPatch) -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(6, 3, 8, 10, 12, 4, 20, 2, 9, 2.0)
    ref = correlation(gmap, pyr, ep, ed, coords, backend="torch")
    _forbid(monkeypatch, "_correlation_torch")
    with torch.no_grad():  # inference: even a grad-requiring input goes to C++
        out = correlation(gmap.requires_grad_(), pyr, ep, ed, coords)
    torch.testing.assert_close(out, ref.detach(), rtol=1e-5, atol=1e-5)
    gmap.requires_grad_(False)
    out = correlation(gmap, pyr, ep, ed, coords)  # grad mode on but nothing requires grad
    torch.testing.assert_close(out, ref.detach(), rtol=1e-5, atol=1e-5)


def test_auto_uses_torch_when_gradients_are_needed(monkeypatch: pytest.MonkeyPatch) -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(8, 3, 8, 10, 12, 4, 20, 2, 9, 2.0)
    g_ref = gmap.clone().requires_grad_()
    correlation(g_ref, pyr, ep, ed, coords, backend="torch").square().sum().backward()
    _forbid(monkeypatch, "_correlation_cpp")
    g = gmap.clone().requires_grad_()
    out = correlation(g, pyr, ep, ed, coords)
    assert out.requires_grad
    out.square().sum().backward()
    assert g.grad is not None and float(g.grad.abs().max()) > 0
    torch.testing.assert_close(g.grad, g_ref.grad)
    # float64 inputs also take the reference path
    out64 = correlation(gmap.double(), [p.double() for p in pyr], ep, ed, coords.double())
    assert out64.dtype == torch.float64


def test_backend_argument_is_checked() -> None:
    gmap, pyr, ep, ed, coords = correlation_problem(9, 2, 8, 10, 12, 3, 4, 2, 9, 0.0)
    with pytest.raises(ConfigError, match="backend"):
        correlation(gmap, pyr, ep, ed, coords, backend="cuda")
    with pytest.raises(ConfigError, match="autograd"):
        correlation(gmap.requires_grad_(), pyr, ep, ed, coords, backend="cpp")
    with pytest.raises(ConfigError, match="float32"):
        correlation(gmap.detach().double(), pyr, ep, ed, coords, backend="cpp")
