"""C++ reprojection kernel and its per-patch GTSAM CustomFactors agree with the torch terms."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch

from avio import _cpp
from avio.backend.gtsam_window import insert_states, visual_problem
from avio.backend.visual_terms import linearize_edges
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window
from avio.factors.keys import D, X
from avio.factors.reprojection import ReprojectionCache, patch_factor, reprojection_terms

SMALL = WindowPreset(5, 8, 4)


def _window_with_masked_edges():
    w = make_synthetic_window(21, SMALL)
    w.inv_depth[0] = -0.5  # behind every target camera
    w.patch_uv[1] = [740.0, 20.0]  # near the corner: some targets see it out of view
    w.inv_depth[1] = 2.0
    return w


def test_kernel_equals_torch_terms_including_masks() -> None:
    w = _window_with_masked_edges()
    res, Js, Jd, Jz, valid = reprojection_terms(visual_problem(w), w.R_wb, w.t_wb, w.inv_depth)
    T = torch.as_tensor
    lin = linearize_edges(T(w.R_wb), T(w.t_wb), T(w.inv_depth), T(w.patch_uv),
                          T(w.patch_frame), T(w.edge_patch), T(w.edge_dst), T(w.target_uv),
                          T(w.intrinsics), T(w.T_bc), tuple(w.image_size))
    np.testing.assert_array_equal(valid, lin.valid.numpy())
    assert not valid.all() and valid.sum() > 0.8 * valid.size
    assert not valid[w.edge_patch == 0].any()
    np.testing.assert_allclose(res, lin.residual.numpy(), atol=1e-9)
    v = valid
    np.testing.assert_allclose(Js[v], lin.J_src.numpy()[v], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(Jd[v], lin.J_dst.numpy()[v], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(Jz[v], lin.J_depth.numpy()[v], rtol=1e-10, atol=1e-8)
    assert np.all(res[~v] == 0)


def test_kernel_rejects_bad_input() -> None:
    w = make_synthetic_window(1, SMALL)
    p = visual_problem(w)
    with pytest.raises(ValueError, match="t_wb"):
        reprojection_terms(p, w.R_wb, w.t_wb[:-1], w.inv_depth)
    p.edge_dst = p.edge_dst + 50
    with pytest.raises(IndexError):
        reprojection_terms(p, w.R_wb, w.t_wb, w.inv_depth)
    with pytest.raises(TypeError):
        _cpp.reprojection_batch(w.R_wb)


def _values(w) -> gtsam.Values:
    v = gtsam.Values()
    insert_states(w, v, with_imu=False)
    return v


def test_patch_factor_linearization_matches_kernel_and_differences() -> None:
    w = _window_with_masked_edges()
    cache = ReprojectionCache(visual_problem(w), w.n_frames)
    values = _values(w)
    cache.update(values)
    res, Js, Jd, Jz, valid = reprojection_terms(visual_problem(w), w.R_wb, w.t_wb, w.inv_depth)
    for k in (1, 3, 7):
        f = patch_factor(cache, k)
        edges = np.nonzero(w.edge_patch == k)[0]
        sw = np.sqrt(w.weight[edges] * valid[edges][:, None])
        err = f.unwhitenedError(values)
        np.testing.assert_allclose(err, (-sw * res[edges]).ravel(), atol=1e-9)
        assert abs(f.error(values) - 0.5 * float(err @ err)) < 1e-9
        # Jacobians by central differences of the factor error through Values.retract.
        jf = f.linearize(values)
        A, b = jf.jacobian()
        np.testing.assert_allclose(b, -err, atol=1e-9)
        keys = list(f.keys())
        dims = [6, 1] + [6] * (len(keys) - 2)
        col = 0
        for key, dim in zip(keys, dims, strict=True):
            for c in range(dim):
                h = 1e-6 if dim == 6 else 1e-7
                vec = np.zeros(dim)
                vec[c] = h
                plus = values.retract(_delta(keys, dims, key, vec))
                minus = values.retract(_delta(keys, dims, key, -vec))
                cache_p = ReprojectionCache(visual_problem(w), w.n_frames)
                cache_p.update(plus)
                ep = patch_factor(cache_p, k).unwhitenedError(plus)
                cache_p.update(minus)
                em = patch_factor(cache_p, k).unwhitenedError(minus)
                mask = valid[edges].repeat(2)
                fd = (ep - em) / (2 * h)
                np.testing.assert_allclose(A[mask, col], fd[mask], rtol=1e-4,
                                           atol=1e-4 * (1 + np.abs(fd).max()))
                col += 1


def _delta(keys, dims, key, vec) -> gtsam.VectorValues:
    d = gtsam.VectorValues()
    for kk, dd in zip(keys, dims, strict=True):
        d.insert(kk, vec if kk == key else np.zeros(dd))
    return d


def test_stale_cache_is_detected_and_recomputed() -> None:
    w = make_synthetic_window(4, SMALL)
    cache = ReprojectionCache(visual_problem(w), w.n_frames)
    values = _values(w)
    cache.update(values)
    moved = gtsam.Values(values)
    moved.update(D(2), np.array([w.inv_depth[2] * 1.3]))
    moved.update(X(int(w.patch_frame[5])), gtsam.Pose3(
        moved.atPose3(X(int(w.patch_frame[5]))).matrix() @ gtsam.Pose3.Expmap(
            np.array([0.01, 0, 0, 0.05, 0, 0])).matrix()))
    fresh = ReprojectionCache(visual_problem(w), w.n_frames)
    fresh.update(moved)
    for k in (2, 5):
        stale = patch_factor(cache, k).linearize(moved).jacobian()
        ref = patch_factor(fresh, k).linearize(moved).jacobian()
        np.testing.assert_allclose(stale[0], ref[0], atol=1e-12)
        np.testing.assert_allclose(stale[1], ref[1], atol=1e-12)
