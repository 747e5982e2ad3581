"""The visual terms of a window with the inverse depths eliminated, in numpy (GTSAM's fast path).

``VisualSchur`` assembles the whitened reprojection normal equations of all edges in a few numpy
calls, from the same batched C++ kernel as the per-patch CustomFactors
(``avio.factors.reprojection.reprojection_terms``: the same Jacobians, weights and masks), and
eliminates the inverse depths by a Schur complement, so that GTSAM's linear solver sees only the
poses (``avio.backend.gtsam_window``'s default path, which never calls the CustomFactors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.factors.reprojection import VisualProblem, reprojection_terms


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
