"""The fast paths compute the same numbers as the straightforward ones they replace.

GTSAM window: the batched depth-Schur path (default) against the all-GTSAM reference
(per-patch CustomFactors, GTSAM eliminating everything); the reduced visual system against a
dense Schur complement of GTSAM's own linearisation; the vectorised preintegration with
padded steps anywhere (identity steps) against dropping those steps.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch

from avio.backend.gtsam_window import (
    build_graph,
    gauss_newton,
    graph_cost,
    solve_window,
    visual_problem,
    window_from_values,
)
from avio.backend.marginalization import marginalize_oldest
from avio.backend.problem import SolveConfig
from avio.backend.visual_schur import VisualSchur
from avio.data.types import ImuNoise
from avio.errors import ConfigError
from avio.eval.profiling import profile_preset, time_call
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window
from avio.factors.keys import D, X
from avio.imu.preintegration import preintegrate

SMALL = WindowPreset(5, 8, 4)


def _max_state_diff(a, b) -> float:  # noqa: ANN001 - two Windows
    return max(float(np.abs(getattr(a, n) - getattr(b, n)).max())
               for n in ("R_wb", "t_wb", "v_w", "bias_acc", "bias_gyro", "inv_depth"))


@pytest.mark.parametrize("mode", ["learned", "random_walk"])
def test_schur_path_equals_gtsam_reference_in_imu_modes(mode: str) -> None:
    cfg = SolveConfig(mode=mode)
    w = make_synthetic_window(4, WindowPreset(6, 8, 4))
    for window in (w, marginalize_oldest(solve_window(w, cfg).window, cfg)):
        fast = solve_window(window, cfg, schur=True)
        ref = solve_window(window, cfg, schur=False)
        assert _max_state_diff(fast.window, ref.window) < 1e-9
        assert abs(fast.cost - ref.cost) <= 1e-9 * max(1.0, ref.cost)
        # The solution moved: the comparison is not between two unchanged starts.
        assert np.abs(fast.window.t_wb - window.t_wb).max() > 1e-4


@pytest.mark.parametrize("n_fixed", [1, 2])
def test_schur_path_equals_gtsam_reference_in_visual_mode(n_fixed: int) -> None:
    cfg = SolveConfig(mode="visual", n_fixed=n_fixed)
    w = make_synthetic_window(5, SMALL)
    fast = solve_window(w, cfg, schur=True).window
    ref = solve_window(w, cfg, schur=False).window
    # The monocular window is poorly conditioned (scale held by damping): looser than above.
    assert np.abs(fast.t_wb - ref.t_wb).max() < 1e-8
    np.testing.assert_array_equal(fast.t_wb[:n_fixed], w.t_wb[:n_fixed])
    rel = np.abs(fast.inv_depth - ref.inv_depth) / np.abs(ref.inv_depth)
    assert rel.max() < 1e-7


def test_reduced_visual_system_is_the_schur_complement_of_gtsams_linearisation() -> None:
    w = make_synthetic_window(6, SMALL)
    cfg = SolveConfig(mode="visual", n_fixed=1)
    built = build_graph(w, cfg)
    values = built.values
    built.cache.update(values)
    lin = built.graph.linearize(values)
    poses = [X(k) for k in range(1, w.n_frames)]
    depths = [D(p) for p in range(w.n_patches)]
    ordering = gtsam.Ordering()
    for k in poses + depths:
        ordering.push_back(k)
    A, b = lin.jacobian(ordering)
    H, g = A.T @ A, A.T @ b
    n = 6 * len(poses)
    damping = 1e-3
    Hdd = np.diag(H[n:, n:]) + damping
    assert np.abs(H[n:, n:] - np.diag(np.diag(H[n:, n:]))).max() == 0  # depths decouple
    S_ref = H[:n, :n] - H[:n, n:] @ np.diag(1 / Hdd) @ H[n:, :n]
    y_ref = g[:n] - H[:n, n:] @ (g[n:] / Hdd)
    schur = VisualSchur(visual_problem(w), w.n_frames, frozenset({0}))
    red = schur.reduce(w.R_wb, w.t_wb, w.inv_depth, damping)  # the C++ accumulation
    scale = np.abs(S_ref).max()
    assert np.abs(red.S - S_ref).max() < 1e-10 * scale
    assert np.abs(red.y - y_ref).max() < 1e-10 * np.abs(y_ref).max()
    num = schur.reduce(w.R_wb, w.t_wb, w.inv_depth, damping, reference=True)  # numpy assembly
    for a, b in ((red.S, num.S), (red.y, num.y), (red.H_xd, num.H_xd), (red.H_dd, num.H_dd),
                 (red.g_d, num.g_d)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(np.abs(b).max(), 1.0))
    # The back-substituted depth step solves the depth rows of the damped full system.
    dx = np.linalg.solve(S_ref + damping * np.eye(n), y_ref)
    dd = red.depth_step(dx)
    np.testing.assert_allclose(Hdd * dd + H[n:, :n] @ dx, g[n:], rtol=0,
                               atol=1e-9 * np.abs(g[n:]).max())


def test_padded_steps_anywhere_are_identity_steps() -> None:
    rng = np.random.default_rng(11)
    B, N = 3, 14
    acc = torch.tensor(rng.normal(size=(B, N, 3)) + [0, 0, 9.81])
    gyro = torch.tensor(rng.normal(size=(B, N, 3)) * 0.7)
    dt = torch.tensor(rng.uniform(0.004, 0.006, size=(B, N)))
    mask = torch.tensor(rng.random((B, N)) > 0.3)
    mask[:, 0] = True
    ba = torch.tensor(rng.normal(size=(B, 3)) * 0.1)
    bg = torch.tensor(rng.normal(size=(B, 3)) * 0.01)
    params = ImuNoise(acc_noise_density=0.02, gyro_noise_density=0.002, acc_random_walk=0.003,
                      gyro_random_walk=2e-5)
    for scheme in ("tangent", "product"):
        both = preintegrate(acc, gyro, dt, ba, bg, params, mask=mask, scheme=scheme,
                            combined=True)
        for i in range(B):
            m = mask[i]
            alone = preintegrate(acc[i:i + 1, m], gyro[i:i + 1, m], dt[i:i + 1, m],
                                 ba[i:i + 1], bg[i:i + 1], params, scheme=scheme,
                                 combined=True)
            for name in ("dt", "dR", "dp", "dv", "theta", "cov", "cov_combined", "J_R_bg",
                         "J_p_ba", "J_p_bg", "J_v_ba", "J_v_bg"):
                x, y = getattr(both, name)[i], getattr(alone, name)[0]
                assert (x - y).abs().max() <= 1e-14 * max(1.0, float(y.abs().max())), name


def test_both_paths_on_one_built_graph_keep_their_own_damping() -> None:
    """The damping factors are cached per path (the fast path leaves the depths out)."""
    cfg = SolveConfig(mode="learned")
    w = make_synthetic_window(12, SMALL)
    built = build_graph(w, cfg)
    fast = window_from_values(w, gauss_newton(built, 2, 1e-2, schur=True), True)
    ref = window_from_values(w, gauss_newton(built, 2, 1e-2, schur=False), True)
    assert _max_state_diff(fast, ref) < 1e-9
    undamped = window_from_values(w, gauss_newton(built, 2, 0.0, schur=False), True)
    assert _max_state_diff(undamped, ref) > 1e-6  # the damping matters at this size


def test_profiling_reports_every_part_and_rejects_bad_repeats() -> None:
    out = profile_preset("tiny", SolveConfig(mode="learned"), repeats=1, reference=True)
    assert {"gtsam step", "gtsam step (reference)", "torch GN forward",
            "torch GN backward"} <= set(out)
    assert all(t.wall_ms > 0 and t.cpu_ms >= 0 for t in out.values())
    with pytest.raises(ConfigError, match="repeats"):
        time_call(lambda: None, 0)


@pytest.mark.parametrize("mode", ["visual", "learned", "random_walk"])
def test_batched_cost_equals_the_custom_factor_graph_error(mode: str) -> None:
    cfg = SolveConfig(mode=mode, n_fixed=2)
    w = make_synthetic_window(14, SMALL)
    built = build_graph(w, cfg)
    values = solve_window(w, cfg).values  # away from the start
    ref = graph_cost(built, values, reference=True)
    assert ref > 0
    assert abs(graph_cost(built, values) - ref) <= 1e-12 * ref


def test_schur_path_without_any_edge_equals_reference() -> None:
    """IMU-only window (every edge dropped): depths get no step, the states still agree."""
    w = make_synthetic_window(15, WindowPreset(4, 3, 2)).copy()
    w.edge_patch, w.edge_dst = w.edge_patch[:0], w.edge_dst[:0]
    w.target_uv, w.weight = w.target_uv[:0], w.weight[:0]
    w.validate()
    cfg = SolveConfig(mode="learned")
    fast = solve_window(w, cfg).window
    ref = solve_window(w, cfg, schur=False).window
    assert _max_state_diff(fast, ref) < 1e-9
    np.testing.assert_array_equal(fast.inv_depth, w.inv_depth)
