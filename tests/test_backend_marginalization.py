"""The fast marginalisation of the oldest keyframe equals the full-graph reference."""

from __future__ import annotations

import numpy as np
import pytest

from avio.backend.gtsam_window import solve_window
from avio.backend.marginalization import marginal_information, marginalize_oldest
from avio.backend.problem import SolveConfig
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window

# relative to the largest entry: H holds IMU-tight blocks (~1e7) and the Schur complement
# subtracts products of that size, so rounding differs from the reference's order at ~1e-8; the
# linear term of a re-centred prior is itself a difference of such products (b - A delta):
# 1e-5 of its largest entry (the next test checks the solved states to 1e-9)
TOL_H, TOL_G = 1e-6, 1e-5


def _cfg(mode: str, **kw) -> SolveConfig:
    """``learned_chain``: the learned mode with the between-bias factors."""
    if mode == "learned_chain":
        return SolveConfig(mode="learned", bias_chain=True, **kw)
    return SolveConfig(mode=mode, **kw)


def _assert_same_information(window, cfg: SolveConfig) -> None:
    frames, H, g = marginal_information(window, cfg)
    ref_frames, H_ref, g_ref = marginal_information(window, cfg, reference=True)
    assert frames == ref_frames
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=TOL_H * np.abs(H_ref).max())
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=TOL_G * np.abs(g_ref).max())


@pytest.mark.parametrize("mode", ["learned", "learned_chain", "random_walk"])
def test_fast_marginalisation_equals_the_graph_reference_over_three_slides(mode: str) -> None:
    """First-keyframe priors at the first slide, the previous prior (re-centred away from its
    linearisation point by the solve) at the later ones."""
    cfg = _cfg(mode)
    w = solve_window(make_synthetic_window(3, WindowPreset(7, 10, 4)), cfg).window
    for _ in range(3):
        _assert_same_information(w, cfg)
        w = solve_window(marginalize_oldest(w, cfg), cfg).window
    assert w.prior is not None and w.n_frames == 4


def test_fast_marginalisation_with_zero_velocity_and_a_frame_without_patches() -> None:
    cfg = SolveConfig(mode="learned")
    w = solve_window(make_synthetic_window(5, WindowPreset(6, 8, 4)), cfg).window
    w.zero_velocity = np.array([True, False, True, False, False, False])
    _assert_same_information(w, cfg)
    # keyframe 0 without patches: only the IMU factor and priors are marginalised
    keep = w.patch_frame != 0
    new = np.cumsum(keep) - 1
    e = keep[w.edge_patch]
    w.inv_depth, w.patch_uv = w.inv_depth[keep], w.patch_uv[keep]
    w.patch_frame = w.patch_frame[keep]
    w.edge_patch, w.edge_dst = new[w.edge_patch[e]], w.edge_dst[e]
    w.target_uv, w.weight = w.target_uv[e], w.weight[e]
    w.validate()
    _assert_same_information(w, cfg)


@pytest.mark.parametrize("mode", ["learned", "learned_chain", "random_walk"])
def test_the_next_solve_is_the_same_with_either_prior(mode: str) -> None:
    """What matters downstream: the window solved with the fast prior lands where it lands with
    the reference prior."""
    cfg = _cfg(mode)
    w = solve_window(make_synthetic_window(9, WindowPreset(6, 8, 4)), cfg).window
    fast, ref = marginalize_oldest(w, cfg), marginalize_oldest(w, cfg, reference=True)
    np.testing.assert_array_equal(fast.prior.frames, ref.prior.frames)
    for _ in range(2):
        a, b = solve_window(fast, cfg).window, solve_window(ref, cfg).window
        np.testing.assert_allclose(a.t_wb, b.t_wb, atol=1e-9)
        np.testing.assert_allclose(a.R_wb, b.R_wb, atol=1e-9)
        np.testing.assert_allclose(a.v_w, b.v_w, atol=1e-8)
        np.testing.assert_allclose(a.bias_acc, b.bias_acc, atol=1e-8)
        np.testing.assert_allclose(a.inv_depth, b.inv_depth, rtol=1e-7, atol=1e-8)
        fast, ref = marginalize_oldest(a, cfg), marginalize_oldest(b, cfg, reference=True)
