"""Marginalise the oldest keyframe of a window into a Gaussian prior on what remains.

The factors touching the oldest keyframe's states (X0, V0, B0) and the inverse depths anchored
in it -- their patches' reprojection factors, the first IMU factor, its bias prior, the
previous marginalisation prior or the first-keyframe priors -- are linearised at the current
estimate and the eliminated variables are removed by a Schur complement of that linear system.
The visual part comes from the batched kernel with the depths eliminated (``VisualSchur``), and
GTSAM linearises the IMU factor and the priors (the previous prior as its LinearContainerFactor);
the full-graph version (every CustomFactor linearised by GTSAM, one
dense Schur complement over ~250 columns) is kept as the reference. The result is stored as a
``MarginalPrior`` (Jacobian form A, b on the surviving keyframes' 15-dim states) which GTSAM reads
as a ``LinearContainerFactor`` and the torch replica as a linear residual, gauge included.

Edges of patches anchored in later keyframes that observe the oldest keyframe are dropped, as
DPVO drops them: keeping them would couple the surviving inverse depths in the prior and break
the diagonal depth block that the Schur complement of both solvers relies on.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from avio.backend.gtsam_window import (
    add_first_priors,
    add_imu_factors,
    build_graph,
    insert_states,
    prior_container,
)
from avio.backend.problem import SolveConfig
from avio.backend.visual_schur import VisualSchur
from avio.backend.window import STATE_DIM, MarginalPrior, Window
from avio.errors import ConfigError
from avio.factors.keys import B, D, V, X
from avio.factors.reprojection import VisualProblem
from avio.geometry.se3 import pose_to_gtsam

EIG_FLOOR = 1e-9  # relative eigenvalue floor of the marginal information (gauge directions)


def _block_of(key: int) -> tuple[int, int, int] | None:
    """(frame, column offset, dim) of a keyframe-state key in the 15-dim state, else None."""
    sym = gtsam.Symbol(key)
    ch, idx = chr(sym.chr()), int(sym.index())
    return {"x": (idx, 0, 6), "v": (idx, 6, 3), "b": (idx, 9, 6)}.get(ch)


def marginal_information(window: Window, config: SolveConfig, reference: bool = False
                         ) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Schur complement of the oldest keyframe's factors: the surviving frames they touch and
    the information (H', g') on those frames' 15-dim states (frame-major, zero blocks for
    states no factor touches).

    Fast path (default): the visual terms of keyframe 0's patches come from the batched kernel
    with their depths eliminated (``VisualSchur``), and GTSAM linearises only the IMU factor and
    priors of keyframe 0 (the previous marginalisation prior included).
    ``reference`` linearises the full graph of CustomFactors and eliminates with one dense
    Schur complement; both agree to rounding (``tests/test_backend_marginalization.py``).
    """
    if not config.uses_imu:
        raise ConfigError("marginalisation is implemented for the IMU modes only")
    if reference:
        return _marginal_information_graph(window, config)
    K = window.n_frames
    H = np.zeros((K * STATE_DIM, K * STATE_DIM))
    g = np.zeros(K * STATE_DIM)
    touched = {0}
    _add_oldest_visual(window, H, g, touched)
    # the IMU factor of interval 0, keyframe 0's bias and zero-velocity priors, and the previous
    # prior (when it holds keyframe 0) or the gauge priors, linearised by GTSAM
    states = gtsam.Values()
    insert_states(window, states, with_imu=True, depths=False)
    other = gtsam.NonlinearFactorGraph()
    add_imu_factors(window, config, other, frames=[0])
    if window.prior is None:
        add_first_priors(window, config, other)
    elif np.any(np.asarray(window.prior.frames) == 0):
        other.add(prior_container(window.prior))
    lin = other.linearize(states)
    keys = sorted({k for i in range(lin.size()) for k in lin.at(i).keys()})
    if keys:
        ordering = gtsam.Ordering()
        for k in keys:
            ordering.push_back(k)
        A, b = lin.jacobian(ordering)
        cols = np.concatenate([_columns(k) for k in keys])
        H[np.ix_(cols, cols)] += A.T @ A
        g[cols] += A.T @ b
        touched |= {_block_of(k)[0] for k in keys}
    kept = sorted(touched - {0})
    keep = np.concatenate([np.arange(f * STATE_DIM, (f + 1) * STATE_DIM) for f in kept])
    H_s, g_s = schur_complement(H, g, np.arange(STATE_DIM), keep)
    return kept, H_s, g_s


def _columns(key: int) -> np.ndarray:
    """Columns of a keyframe-state key in the frame-major 15-dim layout of the window."""
    f, off, dim = _block_of(key)
    return np.arange(f * STATE_DIM + off, f * STATE_DIM + off + dim)


def _add_oldest_visual(window: Window, H: np.ndarray, g: np.ndarray, touched: set[int]) -> None:
    """Add the reprojection terms of keyframe 0's patches (all their edges) with their inverse
    depths eliminated to (H, g) on the poses, and the frames they observe to ``touched``."""
    sel = np.nonzero(window.patch_frame == 0)[0]
    if sel.size == 0:
        return
    e = np.isin(window.edge_patch, sel)
    if not e.any():
        return
    local = np.full(window.n_patches, -1, dtype=window.edge_patch.dtype)
    local[sel] = np.arange(sel.size)
    problem = VisualProblem(window.patch_uv[sel], window.patch_frame[sel],
                            local[window.edge_patch[e]], window.edge_dst[e],
                            window.target_uv[e], window.weight[e], window.intrinsics,
                            window.T_bc, window.image_size)
    K = window.n_frames
    red = VisualSchur(problem, K).reduce(np.asarray(window.R_wb, dtype=np.float64),
                                         np.asarray(window.t_wb, dtype=np.float64),
                                         np.asarray(window.inv_depth, dtype=np.float64)[sel], 0.0)
    cols = (np.arange(K)[:, None] * STATE_DIM + np.arange(6)).reshape(-1)
    H[np.ix_(cols, cols)] += red.S
    g[cols] += red.y
    touched |= set(np.asarray(window.edge_dst[e]).tolist())


def _marginal_information_graph(window: Window, config: SolveConfig
                                ) -> tuple[list[int], np.ndarray, np.ndarray]:
    """``marginal_information`` by the full factor graph (the reference)."""
    built = build_graph(window, config)
    values = built.values
    built.cache.update(values)
    drop = {X(0), V(0), B(0)} | {D(int(p)) for p in np.nonzero(window.patch_frame == 0)[0]}
    gfg = gtsam.GaussianFactorGraph()
    for i in range(built.graph.size()):
        f = built.graph.at(i)
        if f is None or not (set(f.keys()) & drop):
            continue
        if any(chr(gtsam.Symbol(k).chr()) == "d" and k not in drop for k in f.keys()):
            continue  # a later patch observing keyframe 0: its edges into 0 are dropped
        gfg.push_back(f.linearize(values))
    keys = sorted({k for i in range(gfg.size()) for k in gfg.at(i).keys()})
    m_keys = [k for k in keys if k in drop]
    s_keys = [k for k in keys if k not in drop]
    ordering = gtsam.Ordering()
    for k in m_keys + s_keys:
        ordering.push_back(k)
    A, b = gfg.jacobian(ordering)
    H = A.T @ A
    g = A.T @ b
    n_m = sum(built.dims[k] for k in m_keys)
    H_s, g_s = schur_complement(H, g, np.arange(n_m), np.arange(n_m, H.shape[0]))
    # from the key layout of s_keys to the frame-major layout of the frames they belong to
    frames = sorted({_block_of(k)[0] for k in s_keys})
    col_of = {f: m * STATE_DIM for m, f in enumerate(frames)}
    idx = np.concatenate([col_of[f] + off + np.arange(dim)
                          for f, off, dim in map(_block_of, s_keys)])
    n = len(frames) * STATE_DIM
    H_f, g_f = np.zeros((n, n)), np.zeros(n)
    H_f[np.ix_(idx, idx)] = H_s
    g_f[idx] = g_s
    return frames, H_f, g_f


def schur_complement(H: np.ndarray, g: np.ndarray, drop: np.ndarray, keep: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The information (H', g') of the ``keep`` coordinates once ``drop`` is marginalised out
    of the Gaussian (H, g): H' = H_kk - H_kd H_dd^+ H_dk, g' = g_k - H_kd H_dd^+ g_d."""
    Hdd_inv = np.linalg.pinv(H[np.ix_(drop, drop)], hermitian=True)
    Hkd = H[np.ix_(keep, drop)]
    H_s = H[np.ix_(keep, keep)] - Hkd @ Hdd_inv @ Hkd.T
    return 0.5 * (H_s + H_s.T), g[keep] - Hkd @ Hdd_inv @ g[drop]


def marginalize_oldest(window: Window, config: SolveConfig, reference: bool = False) -> Window:
    """The window without keyframe 0, carrying the marginalisation prior on the rest."""
    if window.n_frames < 2:
        raise ConfigError("cannot marginalise the only keyframe of a window")
    frames, H, g = marginal_information(window, config, reference=reference)
    A, b_vec = jacobian_form(H, g)
    # Linearisation point: the current estimate of the surviving frames (re-indexed by -1).
    fr = np.array(frames, dtype=np.int64)
    prior = MarginalPrior(
        frames=fr - 1, A=A, b=b_vec, R_lin=window.R_wb[fr].copy(), t_lin=window.t_wb[fr].copy(),
        v_lin=window.v_w[fr].copy(), ba_lin=window.bias_acc[fr].copy(),
        bg_lin=window.bias_gyro[fr].copy())
    out = drop_oldest(window)
    out.prior = prior
    out.validate()
    return out


def jacobian_form(H: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) with A^T A = H and A^T b = g, from the eigen-decomposition of H (gauge-safe:
    directions below EIG_FLOOR of the largest eigenvalue carry no information)."""
    lam, U = np.linalg.eigh(0.5 * (H + H.T))
    keep = lam > EIG_FLOOR * max(lam.max(), 1e-300)
    A = np.sqrt(lam[keep])[:, None] * U[:, keep].T
    return A, (U[:, keep].T @ g) / np.sqrt(lam[keep])


def drop_prior_frame(prior: MarginalPrior, k: int) -> MarginalPrior:
    """The prior after window frame ``k`` left without being marginalised through its other
    factors (a culled keyframe): its block is marginalised out of the prior's Gaussian alone
    (Schur complement of the prior's information), and later frame indices move down by one."""
    frames = np.asarray(prior.frames, dtype=np.int64)
    shift = lambda f: np.where(f > k, f - 1, f)  # noqa: E731
    hit = np.nonzero(frames == k)[0]
    if hit.size == 0:
        return dataclasses.replace(prior, frames=shift(frames))
    m = int(hit[0])
    n = frames.size * STATE_DIM
    d = np.arange(m * STATE_DIM, (m + 1) * STATE_DIM)
    s = np.setdiff1d(np.arange(n), d)
    A, b = jacobian_form(*schur_complement(prior.A.T @ prior.A, prior.A.T @ prior.b, d, s))
    keep = np.arange(frames.size) != m
    return MarginalPrior(frames=shift(frames[keep]), A=A, b=b, R_lin=prior.R_lin[keep],
                         t_lin=prior.t_lin[keep], v_lin=prior.v_lin[keep],
                         ba_lin=prior.ba_lin[keep], bg_lin=prior.bg_lin[keep])


def drop_oldest(window: Window) -> Window:
    """The window without keyframe 0, its patches, the edges into it and its IMU interval."""
    keep_p = window.patch_frame != 0
    new_index = np.cumsum(keep_p) - 1
    keep_e = keep_p[window.edge_patch] & (window.edge_dst != 0)
    w = window.copy()
    K = window.n_frames
    sl = slice(1, K)
    return Window(
        t_ns=w.t_ns[sl], R_wb=w.R_wb[sl], t_wb=w.t_wb[sl], v_w=w.v_w[sl],
        bias_acc=w.bias_acc[sl], bias_gyro=w.bias_gyro[sl], inv_depth=w.inv_depth[keep_p],
        patch_uv=w.patch_uv[keep_p], patch_frame=w.patch_frame[keep_p] - 1,
        edge_patch=new_index[w.edge_patch[keep_e]], edge_dst=w.edge_dst[keep_e] - 1,
        target_uv=w.target_uv[keep_e], weight=w.weight[keep_e], intrinsics=w.intrinsics,
        image_size=w.image_size, T_bc=w.T_bc, imu_acc=w.imu_acc[1:], imu_gyro=w.imu_gyro[1:],
        imu_dt=w.imu_dt[1:], imu_mask=w.imu_mask[1:], bias_pred_acc=w.bias_pred_acc[sl],
        bias_pred_gyro=w.bias_pred_gyro[sl], imu=w.imu, prior=None,
        zero_velocity=None if w.zero_velocity is None else w.zero_velocity[sl])


def prior_error(window: Window) -> float:
    """0.5 |A delta - b|^2 of the window's prior at its current states (0 without prior)."""
    p = window.prior
    if p is None:
        return 0.0
    values = gtsam.Values()
    for k in p.frames:
        k = int(k)
        values.insert(X(k), pose_to_gtsam(window.R_wb[k], window.t_wb[k]))
        values.insert(V(k), window.v_w[k].astype(np.float64))
        values.insert(B(k), gtsam.imuBias.ConstantBias(window.bias_acc[k], window.bias_gyro[k]))
    return float(prior_container(p).error(values))
