"""GTSAM reprojection factors over the C++ kernel: one ``gtsam.CustomFactor`` per patch.

Each factor carries all observations of one patch (keys: source pose, its inverse depth, the
target poses). Residuals and Jacobians of ALL edges are computed in one batched C++ call
(``avio._cpp.reprojection_batch``) by ``ReprojectionCache.update(values)`` before each
linearisation; each callback then only slices its rows. A callback checks that its own inverse
depth and source pose are those the cache was computed at and otherwise recomputes its own edges
with the same kernel, so a factor is always evaluated at the Values it is given (the check does
not cover target poses alone changing; ``update`` before linearising, as the window solver does).
Error = sqrt(w) * (prediction - target) with w the edge weight (0 for masked edges), unit noise,
so the GN normal equations are J^T W J as in the torch replica.

``VisualSchur`` assembles the same normal equations for all edges at once and eliminates the
inverse depths (the GTSAM window's fast path, which never calls the CustomFactors).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from avio import _cpp
from avio.backend.keys import D, X
from avio.backend.visual_terms import MARGIN_PX, MIN_DEPTH


@dataclass
class VisualProblem:
    """The static part of the visual terms (everything but the poses and inverse depths)."""

    patch_uv: np.ndarray
    patch_frame: np.ndarray
    edge_patch: np.ndarray
    edge_dst: np.ndarray
    target_uv: np.ndarray
    weight: np.ndarray
    intrinsics: np.ndarray
    T_bc: np.ndarray
    image_size: np.ndarray
    min_depth: float = MIN_DEPTH
    margin: float = MARGIN_PX


def reprojection_terms(problem: VisualProblem, R_wb: np.ndarray, t_wb: np.ndarray,
                       inv_depth: np.ndarray, edges: np.ndarray | None = None
                       ) -> tuple[np.ndarray, ...]:
    """The C++ kernel on all edges (or the ``edges`` subset): residual, J_src, J_dst, J_d, valid."""
    ep, ed, tg = problem.edge_patch, problem.edge_dst, problem.target_uv
    if edges is not None:
        ep, ed, tg = ep[edges], ed[edges], tg[edges]
    return _cpp.reprojection_batch(
        R_wb, t_wb, inv_depth, problem.patch_uv, problem.patch_frame, ep, ed, tg,
        problem.intrinsics, problem.T_bc, problem.image_size, problem.min_depth, problem.margin)


class ReprojectionCache:
    """Whitened residuals and Jacobians of every edge at one Values, sliced per patch."""

    def __init__(self, problem: VisualProblem, n_frames: int,
                 fixed_poses: dict[int, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        self.problem = problem
        self.n_frames = n_frames
        # Frames held fixed are constants (R, t), not variables: their poses are not in Values
        # and the factors carry no key for them (exactly fixed, as the torch replica does).
        self.fixed = dict(fixed_poses or {})
        P = problem.patch_uv.shape[0]
        order = np.argsort(problem.edge_patch, kind="stable")
        if not np.array_equal(order, np.arange(order.size)):
            raise ValueError("edges must be sorted by patch (as Window stores them)")
        counts = np.bincount(problem.edge_patch, minlength=P)
        self.start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.count = counts
        # Per patch: the unique target frames (slots) other than the source, per edge its slot.
        self.targets: list[np.ndarray] = []
        self.slot = np.full(problem.edge_patch.shape[0], -1, dtype=np.int64)
        for k in range(P):
            sl = slice(self.start[k], self.start[k] + counts[k])
            dst = problem.edge_dst[sl]
            uniq = np.unique(dst[dst != problem.patch_frame[k]])
            self.targets.append(uniq)
            s = np.searchsorted(uniq, dst)
            self.slot[sl] = np.where(dst != problem.patch_frame[k], s, -1)
        self.row = np.arange(problem.edge_patch.shape[0]) - self.start[problem.edge_patch]
        self.max_rows = int(2 * counts.max()) if P else 0
        self.max_slots = max((t.size for t in self.targets), default=0)
        self.depth: list[float] | None = None
        self.t_wb: list[list[float]] | None = None
        self.prepared: list = []

    def _whiten(self, res, Js, Jd, Jz, valid, weight):
        sw = np.sqrt(weight * valid[:, None])
        return -sw * res, sw[..., None] * Js, sw[..., None] * Jd, sw * Jz

    def update(self, values: gtsam.Values) -> None:
        """Run the batched kernel at ``values`` (poses X(k), depths D(p)) for every edge."""
        F, P = self.n_frames, self.problem.patch_uv.shape[0]
        R = np.empty((F, 3, 3))
        t = np.empty((F, 3))
        for k in range(F):
            if k in self.fixed:
                R[k], t[k] = self.fixed[k]
                continue
            pose = values.atPose3(X(k))
            R[k] = pose.rotation().matrix()
            t[k] = pose.translation()
        d = np.fromiter((values.atVector(D(p))[0] for p in range(P)), float, P)
        self.set_state(R, t, d)

    def set_state(self, R: np.ndarray, t: np.ndarray, d: np.ndarray) -> None:
        """Evaluate every edge at poses (R, t) and inverse depths d (what ``update`` reads)."""
        P = self.problem.patch_uv.shape[0]
        res, Js, Jd, Jz, valid = reprojection_terms(self.problem, R, t, d)
        err, Js, Jd, Jz = self._whiten(res, Js, Jd, Jz, valid, self.problem.weight)
        blocks = np.zeros((P, max(self.max_slots, 1), self.max_rows, 6))
        e = np.nonzero(self.slot >= 0)[0]
        pe, se, re = self.problem.edge_patch[e], self.slot[e], self.row[e]
        blocks[pe, se, 2 * re] = Jd[e, 0]
        blocks[pe, se, 2 * re + 1] = Jd[e, 1]
        # Per patch, ready-made views: error, J source pose, J depth, J per target.
        if P and (self.count == self.count[0]).all() and self.count[0] > 0:
            m = int(self.count[0])  # uniform patches: reshape instead of slicing
            n_slots = [t.size for t in self.targets]
            blk = [list(b[:n]) for b, n in zip(blocks, n_slots, strict=True)]
            self.prepared = list(zip(err.reshape(P, 2 * m), Js.reshape(P, 2 * m, 6),
                                     Jz.reshape(P, 2 * m, 1), blk, strict=True))
        else:
            prepared = []
            for k in range(P):
                m, s0 = int(self.count[k]), int(self.start[k])
                sl = slice(s0, s0 + m)
                prepared.append((err[sl].reshape(-1), Js[sl].reshape(2 * m, 6),
                                 Jz[sl].reshape(2 * m, 1),
                                 [blocks[k, j, : 2 * m] for j in range(self.targets[k].size)]))
            self.prepared = prepared
        self.valid = valid
        self.depth = d.tolist()
        self.t_wb = t.tolist()

    def patch_terms(self, k: int, values: gtsam.Values, key_d: int | None = None,
                    key_src: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
        """Error (2m,), J wrt source pose (2m,6), J wrt depth (2m,1), J per target (2m,6)."""
        key_d = D(k) if key_d is None else key_d
        src = int(self.problem.patch_frame[k])
        key_src = X(src) if key_src is None else key_src
        if self.depth is not None and values.atVector(key_d)[0] == self.depth[k]:
            if src in self.fixed or (
                    values.atPose3(key_src).translation().tolist() == self.t_wb[src]):
                return self.prepared[k]
        m = int(self.count[k])
        return self._recompute(k, slice(int(self.start[k]), int(self.start[k]) + m), values)

    def _recompute(self, k: int, sl: slice, values: gtsam.Values):
        """Evaluate one patch's edges directly at ``values`` (cache miss)."""
        F = self.n_frames
        R = np.tile(np.eye(3), (F, 1, 1))
        t = np.zeros((F, 3))
        frames = {int(self.problem.patch_frame[k]), *map(int, self.targets[k])}
        for j in frames:
            if j in self.fixed:
                R[j], t[j] = self.fixed[j]
                continue
            pose = values.atPose3(X(j))
            R[j], t[j] = pose.rotation().matrix(), pose.translation()
        d = np.ones(self.problem.patch_uv.shape[0])
        d[k] = values.atVector(D(k))[0]
        edges = np.arange(sl.start, sl.stop)
        res, Js, Jd, Jz, valid = reprojection_terms(self.problem, R, t, d, edges)
        err, Js, Jd, Jz = self._whiten(res, Js, Jd, Jz, valid, self.problem.weight[edges])
        m = edges.size
        blocks = [np.zeros((2 * m, 6)) for _ in range(self.targets[k].size)]
        for r, e in enumerate(edges):
            s = self.slot[e]
            if s >= 0:
                blocks[s][2 * r: 2 * r + 2] += Jd[r]
        return err.reshape(-1), Js.reshape(2 * m, 6), Jz.reshape(2 * m, 1), blocks


def patch_factor(cache: ReprojectionCache, k: int) -> gtsam.CustomFactor:
    """The CustomFactor of patch k: keys [X(src), D(k), X(targets)...], 2 rows per edge.

    Poses of frames the cache holds fixed are left out of the keys (constants).
    """
    src = int(cache.problem.patch_frame[k])
    targets = [int(j) for j in cache.targets[k]]
    src_free = src not in cache.fixed
    keys = ([X(src)] if src_free else []) + [D(k)]
    slots = [s for s, j in enumerate(targets) if j not in cache.fixed]
    keys += [X(targets[s]) for s in slots]
    m = int(cache.count[k])
    noise = gtsam.noiseModel.Unit.Create(2 * m)
    key_d, key_src = D(k), X(src)
    all_free = src_free and len(slots) == len(targets)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        err, Js, Jz, blocks = cache.patch_terms(k, values, key_d, key_src)
        if H is not None:
            if all_free:
                H[0] = Js
                H[1] = Jz
                for i, blk in enumerate(blocks, 2):
                    H[i] = blk
            else:
                i = 0
                if src_free:
                    H[0] = Js
                    i = 1
                H[i] = Jz
                for n, s in enumerate(slots, i + 1):
                    H[n] = blocks[s]
        return err

    return gtsam.CustomFactor(noise, keys, error)


def reprojection_factors(cache: ReprojectionCache) -> list[gtsam.CustomFactor]:
    """One factor per patch with at least one edge."""
    return [patch_factor(cache, k) for k in range(cache.problem.patch_uv.shape[0])
            if cache.count[k] > 0]


@dataclass
class ReducedVisualSystem:
    """The visual normal equations with the inverse depths eliminated (Schur complement).

    ``S`` (n, n) and ``y`` (n,) over the free pose columns (6 per free frame, in frame order):
    the quadratic 0.5 dx^T S dx - y^T dx that eliminating every depth first leaves on the poses.
    ``H_xd`` (n, P), ``H_dd`` (P,) (damping included) and ``g_d`` (P,) give the depth step back.
    """

    S: np.ndarray
    y: np.ndarray
    H_xd: np.ndarray
    H_dd: np.ndarray
    g_d: np.ndarray

    def depth_step(self, dx: np.ndarray) -> np.ndarray:
        """dd = (g_d - H_xd^T dx) / H_dd; 0 for depths without information (H_dd = 0)."""
        ok = self.H_dd > 0
        return np.where(ok, (self.g_d - self.H_xd.T @ dx) / np.where(ok, self.H_dd, 1.0), 0.0)


class VisualSchur:
    """Assembles the whitened reprojection normal equations of all edges in a few numpy calls
    (the same Jacobians, weights and masks as the per-patch CustomFactors) and eliminates the
    inverse depths, so that the GTSAM solver only sees the poses (``gtsam_window``'s fast path).

    The index structure (edges grouped by frame pair, flat scatter indices) is built once.
    """

    def __init__(self, problem: VisualProblem, n_frames: int,
                 fixed: frozenset[int] = frozenset()) -> None:
        self.problem = problem
        F, P = n_frames, problem.patch_uv.shape[0]
        self.n_frames, self.n_patches = F, P
        self.free = [k for k in range(F) if k not in fixed]
        self.cols = (np.asarray(self.free, dtype=np.int64)[:, None] * 6
                     + np.arange(6)).reshape(-1)
        ep = problem.edge_patch.astype(np.int64)
        src = problem.patch_frame.astype(np.int64)[ep]
        dst = problem.edge_dst.astype(np.int64)
        E = ep.shape[0]
        self.ep = ep
        # Edges grouped by (src, dst) pair and padded to the largest group (pad -> row E = 0).
        pair = src * F + dst
        uniq, inverse, counts = np.unique(pair, return_inverse=True, return_counts=True)
        order = np.argsort(inverse, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        M = int(counts.max()) if E else 0
        self.pad = np.full((uniq.size, M), E, dtype=np.int64)
        rank = np.arange(E) - starts[inverse[order]]
        self.pad[inverse[order], rank] = order
        self.pi, self.pj = uniq // F, uniq % F
        c6 = np.arange(6)
        self.gx_idx = np.concatenate([(src[:, None] * 6 + c6), (dst[:, None] * 6 + c6)], 1)
        self.hxd_idx = (self.gx_idx * P + ep[:, None])

    def reduce(self, R: np.ndarray, t: np.ndarray, d: np.ndarray, damping: float
               ) -> ReducedVisualSystem:
        """Evaluate all edges at (R, t, d) and return the depth-reduced system (damped depths)."""
        F, P = self.n_frames, self.n_patches
        res, Js, Jd, Jz, valid = reprojection_terms(self.problem, R, t, d)
        sw = np.sqrt(self.problem.weight * valid[:, None])  # (E, 2)
        b = sw * res  # -whitened error
        J = np.concatenate([Js, Jd], -1) * sw[..., None]  # (E, 2, 12) whitened [src, dst]
        Jz = sw * Jz  # (E, 2)
        Jp = np.concatenate([J, np.zeros((1, 2, 12))])[self.pad]  # (U, M, 2, 12)
        A = Jp.reshape(Jp.shape[0], 2 * Jp.shape[1], 12)
        Hp = np.matmul(A.transpose(0, 2, 1), A)  # (U, 12, 12)
        Hb = np.zeros((F, F, 6, 6))
        np.add.at(Hb, (self.pi, self.pi), Hp[:, :6, :6])
        np.add.at(Hb, (self.pj, self.pj), Hp[:, 6:, 6:])
        np.add.at(Hb, (self.pi, self.pj), Hp[:, :6, 6:])
        np.add.at(Hb, (self.pj, self.pi), Hp[:, 6:, :6])
        H_xx = Hb.transpose(0, 2, 1, 3).reshape(6 * F, 6 * F)
        gl = np.einsum("erc,er->ec", J, b)  # (E, 12)
        g_x = np.bincount(self.gx_idx.ravel(), gl.ravel(), 6 * F)
        hd = np.einsum("erc,er->ec", J, Jz)
        H_xd = np.bincount(self.hxd_idx.ravel(), hd.ravel(), 6 * F * P).reshape(6 * F, P)
        H_dd = np.bincount(self.ep, (Jz * Jz).sum(1), P) + damping
        g_d = np.bincount(self.ep, (Jz * b).sum(1), P)
        c = self.cols
        H_xd = H_xd[c]
        ok = H_dd > 0
        inv = np.where(ok, 1.0 / np.where(ok, H_dd, 1.0), 0.0)
        # S = H_xx - H_xd H_dd^-1 H_xd^T as one product of an array with its own transpose:
        # numpy runs it as a symmetric rank-k update (exactly symmetric), and OpenBLAS's
        # threaded GEMM, 50-100x slower next to GTSAM's TBB threads on 2 cores, is avoided.
        Hs = H_xd * np.sqrt(inv)
        S = H_xx[np.ix_(c, c)] - Hs @ Hs.T
        y = g_x[c] - H_xd @ (inv * g_d)
        return ReducedVisualSystem(S, y, H_xd, H_dd, g_d)
