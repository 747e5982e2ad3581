"""The visual terms of a window with the inverse depths eliminated (GTSAM's fast path).

``VisualSchur`` gets the whitened reprojection normal equations of all edges from one C++ call
(``avio._cpp.visual_normal_equations``: the same edge kernel, Jacobians, weights and masks as
the per-patch CustomFactors, accumulated edge by edge; a numpy assembly from the per-edge
Jacobians is kept as the reference) and eliminates the inverse depths by a Schur complement, so
that GTSAM's linear solver sees only the poses (``avio.backend.gtsam_window``'s default path,
which never calls the CustomFactors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio import _cpp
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

    def reduce(self, R: np.ndarray, t: np.ndarray, d: np.ndarray, damping: float,
               reference: bool = False) -> ReducedVisualSystem:
        """Evaluate all edges at (R, t, d) and return the depth-reduced system (damped depths).

        The normal equations come from one C++ call that accumulates them edge by edge
        (``avio._cpp.visual_normal_equations``); ``reference`` assembles them in numpy from the
        per-edge Jacobians instead (the same sums in another order: equal to rounding)."""
        if reference:
            H_xx, g_x, H_xd, H_dd, g_d = self._normal_equations_numpy(R, t, d)
        else:
            pr = self.problem
            H_xx, g_x, H_dx, H_dd, g_d, _ = _cpp.visual_normal_equations(
                R, t, d, pr.patch_uv, pr.patch_frame, pr.edge_patch, pr.edge_dst,
                pr.target_uv, pr.weight, pr.intrinsics, pr.T_bc, pr.image_size, pr.min_depth,
                pr.margin)
            H_xd = H_dx.T
        H_dd = H_dd + damping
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

    def _normal_equations_numpy(self, R: np.ndarray, t: np.ndarray, d: np.ndarray
                                ) -> tuple[np.ndarray, ...]:
        """H_xx, g_x, H_xd, H_dd (undamped), g_d assembled in numpy (the reference)."""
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
        H_dd = np.bincount(self.ep, (Jz * Jz).sum(1), P)
        g_d = np.bincount(self.ep, (Jz * b).sum(1), P)
        return H_xx, g_x, H_xd, H_dd, g_d
