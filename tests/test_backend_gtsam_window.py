"""GTSAM window and torch replica: same states after two GN iterations, in every mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.backend.gtsam_window import build_graph, graph_cost, prior_container, solve_window
from avio.backend.marginalization import marginalize_oldest
from avio.backend.problem import SolveConfig
from avio.backend.torch_ba import TorchWindow, window_cost, window_gauss_newton
from avio.errors import ConfigError
from avio.eval.solver_compare import compare_window
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window

SMALL = WindowPreset(5, 8, 4)
TOL = 1e-6


def _cfg(mode: str, **kw) -> SolveConfig:
    """``learned_chain``: the learned mode with the between-bias factors."""
    if mode == "learned_chain":
        return SolveConfig(mode="learned", bias_chain=True, **kw)
    return SolveConfig(mode=mode, **kw)


def _assert_agree(c) -> None:
    assert c.trans_diff_m < TOL and c.rot_diff_rad < TOL and c.vel_diff_mps < TOL
    assert c.bias_diff < TOL and c.invdepth_rel_diff < TOL
    assert abs(c.gtsam_cost - c.torch_cost) <= 1e-8 * max(1.0, c.gtsam_cost)


@pytest.mark.parametrize("mode", ["visual", "learned", "learned_chain", "random_walk"])
def test_solvers_agree_without_prior(mode: str) -> None:
    for seed in (0, 1):
        _assert_agree(compare_window(make_synthetic_window(seed, SMALL), _cfg(mode),
                                     backward=False))


@pytest.mark.parametrize("mode", ["learned", "learned_chain", "random_walk"])
def test_solvers_agree_with_a_yaw_only_first_pose_prior(mode: str) -> None:
    cfg = _cfg(mode, first_tilt_sigma=0.1)
    for seed in (0, 1):
        _assert_agree(compare_window(make_synthetic_window(seed, SMALL), cfg, backward=False))


def test_yaw_only_prior_holds_the_world_z_rotation_and_frees_the_tilts() -> None:
    """The information's rotation block has the body direction of world z as its stiff axis."""
    from avio.backend.problem import first_pose_information
    from avio.geometry.so3_np import so3_exp

    R0 = so3_exp(np.array([0.3, -0.2, 1.1]))
    info = first_pose_information(SolveConfig(first_rot_sigma=1e-3, first_tilt_sigma=0.1), R0)
    u = R0.T @ np.array([0.0, 0.0, 1.0])
    w, vec = np.linalg.eigh(info[:3, :3])
    np.testing.assert_allclose(w, [100.0, 100.0, 1e6], rtol=1e-9)
    np.testing.assert_allclose(abs(vec[:, 2] @ u), 1.0, rtol=1e-9)
    np.testing.assert_allclose(info[3:, 3:], np.eye(3) * 1e6)
    plain = first_pose_information(SolveConfig(first_rot_sigma=1e-3), R0)
    np.testing.assert_allclose(plain, np.eye(6) * 1e6)
    with pytest.raises(ConfigError, match="first_tilt_sigma"):
        SolveConfig(first_tilt_sigma=0.0)


@pytest.mark.parametrize("mode", ["learned", "learned_chain", "random_walk"])
def test_solvers_agree_with_marginalisation_prior(mode: str) -> None:
    cfg = _cfg(mode)
    w = make_synthetic_window(7, WindowPreset(6, 8, 4))
    w2 = marginalize_oldest(solve_window(w, cfg).window, cfg)
    assert w2.prior is not None and w2.n_frames == 5
    assert set(w2.prior.frames.tolist()) <= set(range(5))
    _assert_agree(compare_window(w2, cfg, backward=False))
    # Marginalise once more: the previous prior is folded into the next one.
    w3 = marginalize_oldest(solve_window(w2, cfg).window, cfg)
    _assert_agree(compare_window(w3, cfg, backward=False))


def test_prior_is_psd_and_container_matches_torch_cost() -> None:
    cfg = SolveConfig(mode="learned")
    w = make_synthetic_window(8, WindowPreset(6, 8, 4))
    w2 = marginalize_oldest(solve_window(w, cfg).window, cfg)
    H = w2.prior.A.T @ w2.prior.A
    assert np.linalg.eigvalsh(H).min() > -1e-9 * np.abs(H).max()
    assert np.linalg.matrix_rank(w2.prior.A) == w2.prior.A.shape[0]
    # Evaluate both total costs away from the linearisation point.
    w2.t_wb += 0.01
    built = build_graph(w2, cfg)
    tw = TorchWindow.from_window(w2)
    sol = window_gauss_newton(tw, SolveConfig(mode="learned", iters=0))
    assert abs(graph_cost(built, built.values) - float(window_cost(tw, cfg, sol))) < 1e-7 * (
        1 + graph_cost(built, built.values))
    assert len(prior_container(w2.prior).keys()) == 3 * len(w2.prior.frames)


def test_visual_mode_holds_the_first_frames_exactly() -> None:
    w = make_synthetic_window(13, SMALL)
    for n_fixed in (1, 2):
        out = solve_window(w, SolveConfig(mode="visual", n_fixed=n_fixed)).window
        np.testing.assert_array_equal(out.t_wb[:n_fixed], w.t_wb[:n_fixed])
        np.testing.assert_array_equal(out.R_wb[:n_fixed], w.R_wb[:n_fixed])
        assert np.abs(out.t_wb[n_fixed:] - w.t_wb[n_fixed:]).max() > 1e-4


def test_two_iterations_reduce_the_cost_and_iters_is_honoured() -> None:
    w = make_synthetic_window(9, "cpu")
    cfg0 = SolveConfig(mode="learned", iters=0)
    c0 = solve_window(w, cfg0).cost
    c1 = solve_window(w, SolveConfig(mode="learned", iters=1)).cost
    c2 = solve_window(w, SolveConfig(mode="learned", iters=2)).cost
    assert c2 < c1 < 0.5 * c0


def test_float32_replica_close_to_gtsam() -> None:
    w = make_synthetic_window(10, SMALL)
    c = compare_window(w, SolveConfig(mode="learned"), dtype=torch.float32, backward=False)
    assert c.trans_diff_m < 1e-3 and c.rot_diff_rad < 1e-3 and c.vel_diff_mps < 1e-2


def test_gradients_reach_targets_confidences_and_predicted_biases() -> None:
    w = make_synthetic_window(11, WindowPreset(3, 3, 2), frame_spacing_s=0.05)
    cfg = SolveConfig(mode="learned")
    base = TorchWindow.from_window(w)

    def f(tu, wt, ba_hat, bg_hat):
        tw = TorchWindow.from_window(w)
        tw.target_uv, tw.weight, tw.bias_pred_acc, tw.bias_pred_gyro = tu, wt, ba_hat, bg_hat
        s = window_gauss_newton(tw, cfg)
        return torch.cat([s.t_wb.flatten(), s.v_w.flatten(), s.bias_acc.flatten(),
                          s.inv_depth])

    inputs = tuple(x.clone().requires_grad_() for x in (
        base.target_uv, base.weight, base.bias_pred_acc, base.bias_pred_gyro))
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)
    out = f(*inputs).sum()
    grads = torch.autograd.grad(out, inputs)
    assert all(torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)


def test_bad_configurations_raise() -> None:
    with pytest.raises(ConfigError):
        SolveConfig(mode="nonsense")
    with pytest.raises(ConfigError, match="bias_chain"):
        SolveConfig(mode="random_walk", bias_chain=True)
    cfg = SolveConfig(mode="learned")
    w = make_synthetic_window(12, WindowPreset(6, 4, 2))
    w2 = marginalize_oldest(solve_window(w, cfg).window, cfg)
    with pytest.raises(ConfigError):
        solve_window(w2, SolveConfig(mode="visual"))
    with pytest.raises(ConfigError):
        marginalize_oldest(w, SolveConfig(mode="visual"))
    with pytest.raises(ConfigError):
        window_gauss_newton(TorchWindow.from_window(w), SolveConfig(mode="random_walk"))


def test_vi_replica_stays_finite_without_visual_information_float32() -> None:
    w = make_synthetic_window(14, SMALL)
    tw = TorchWindow.from_window(w, torch.float32)
    tw.weight = torch.zeros_like(tw.weight, requires_grad=True)  # every edge without weight
    tw.inv_depth[0] = -1.0  # and a patch behind its cameras
    sol = window_gauss_newton(tw, SolveConfig(mode="learned"))
    for x in (sol.R_wb, sol.t_wb, sol.v_w, sol.bias_acc, sol.inv_depth):
        assert torch.isfinite(x).all()
    (sol.t_wb.sum() + sol.inv_depth.sum()).backward()
    assert torch.isfinite(tw.weight.grad).all()
    # the depths only feel the damping: unchanged
    np.testing.assert_array_equal(sol.inv_depth.detach().numpy(), tw.inv_depth.numpy())


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_frames=st.integers(2, 4), drop=st.integers(0, 3))
def test_dropping_a_frame_from_a_prior_is_its_gaussian_marginal(seed: int, n_frames: int,
                                                                drop: int) -> None:
    """A culled keyframe leaves the prior as a Gaussian marginal: the covariance and mean of
    the other frames are unchanged, later frame indices move down by one."""
    from avio.backend.marginalization import drop_prior_frame
    from avio.backend.window import STATE_DIM, MarginalPrior

    drop = drop % n_frames
    rng = np.random.default_rng(seed)
    n = n_frames * STATE_DIM
    A = rng.standard_normal((n + 5, n))
    b = rng.standard_normal(n + 5)
    frames = np.arange(n_frames) * 2 + 1  # e.g. [1, 3, 5]: not contiguous
    lin = lambda *s: rng.standard_normal((n_frames, *s))  # noqa: E731
    prior = MarginalPrior(frames=frames, A=A, b=b, R_lin=lin(3, 3), t_lin=lin(3), v_lin=lin(3),
                          ba_lin=lin(3), bg_lin=lin(3))
    k = int(frames[drop])
    out = drop_prior_frame(prior, k)
    keep = np.arange(n_frames) != drop
    assert out.frames.tolist() == [f - 1 if f > k else f for f in frames[keep]]
    np.testing.assert_array_equal(out.v_lin, prior.v_lin[keep])
    cols = np.concatenate([np.arange(m * STATE_DIM, (m + 1) * STATE_DIM)
                           for m in np.nonzero(keep)[0]])
    cov = np.linalg.inv(A.T @ A)
    mean = cov @ A.T @ b
    cov_out = np.linalg.inv(out.A.T @ out.A)
    np.testing.assert_allclose(cov_out, cov[np.ix_(cols, cols)], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(cov_out @ out.A.T @ out.b, mean[cols], rtol=1e-6, atol=1e-8)
    # a frame the prior does not hold only shifts the indices
    assert drop_prior_frame(prior, 0).frames.tolist() == (frames - 1).tolist()
