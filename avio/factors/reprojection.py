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

The same kernel feeds ``avio.backend.visual_schur.VisualSchur``, which assembles the normal
equations of all edges at once and eliminates the inverse depths (the GTSAM window's fast path).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from avio import _cpp
from avio.errors import ArgumentError
from avio.factors.keys import D, X
from avio.geometry.projection import MARGIN_PX, MIN_DEPTH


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
            raise ArgumentError("edges must be sorted by patch (as Window stores them)")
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
