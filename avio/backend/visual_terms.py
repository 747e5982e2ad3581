"""Reprojection residuals with analytic Jacobians in torch, and their Gauss-Newton normal equations.

Same definition as ``avio.geometry.projection.reproject`` (docs/conventions.md, residual r_v)
and the same numbers as the C++ kernel ``avio._cpp.reprojection_batch`` used by the GTSAM factors:
r = p_hat - pi(K, T_c_dst^-1 T_c_src X(uv, d)), T_wc = T_wb T_bc, Jacobians of the predicted pixel
w.r.t. the right perturbations [rot, trans] of the source and target body poses (GTSAM Pose3
convention) and w.r.t. the inverse depth. An edge is masked (weight 0, as DPVO does) when the
point is closer than ``min_depth`` to the target camera, when its projection falls more than
``margin`` pixels outside the image, or when source and target frames coincide.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from avio.geometry.projection import MARGIN_PX, MIN_DEPTH


@dataclass
class EdgeLinearization:
    """Per-edge residual (E,2), Jacobians of the prediction and the validity mask at one point."""

    residual: torch.Tensor  # target - predicted pixel (E, 2)
    J: torch.Tensor  # d pred / d [xi_src (6), xi_dst (6), inv_depth (1)]  (E, 2, 13)
    valid: torch.Tensor  # bool (E,)

    @property
    def J_src(self) -> torch.Tensor:
        """d pred / d xi_src (E, 2, 6)."""
        return self.J[..., 0:6]

    @property
    def J_dst(self) -> torch.Tensor:
        """d pred / d xi_dst (E, 2, 6)."""
        return self.J[..., 6:12]

    @property
    def J_depth(self) -> torch.Tensor:
        """d pred / d inv_depth (E, 2)."""
        return self.J[..., 12]

    def to(self, dtype: torch.dtype) -> EdgeLinearization:
        """The same linearisation cast to ``dtype`` (the mask stays boolean)."""
        return EdgeLinearization(self.residual.to(dtype), self.J.to(dtype), self.valid)


def image_bounds(intrinsics: torch.Tensor, image_size: tuple[float, float] | None
                 ) -> tuple[float, float]:
    """(width, height) of the image; when not given, taken as twice the principal point."""
    if image_size is not None:
        return float(image_size[0]), float(image_size[1])
    return 2.0 * float(intrinsics[2]), 2.0 * float(intrinsics[3])


def linearize_edges(
    R_wb: torch.Tensor, t_wb: torch.Tensor, inv_depth: torch.Tensor,
    patch_uv: torch.Tensor, patch_frame: torch.Tensor,
    edge_patch: torch.Tensor, edge_dst: torch.Tensor, target_uv: torch.Tensor,
    intrinsics: torch.Tensor, T_bc: torch.Tensor,
    image_size: tuple[float, float] | None = None,
    min_depth: float = MIN_DEPTH, margin: float = MARGIN_PX,
) -> EdgeLinearization:
    """Residuals and analytic Jacobians of every edge at the given poses and inverse depths."""
    fx, fy, cx, cy = intrinsics.unbind(-1)
    R_bc, t_bc = T_bc[:3, :3], T_bc[:3, 3]
    src = patch_frame[edge_patch]
    dst = edge_dst
    uv = patch_uv[edge_patch]
    d = inv_depth[edge_patch]
    ray = torch.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, torch.ones_like(d)], -1)
    X_ci = ray / d[:, None]
    p_bi = X_ci @ R_bc.T + t_bc
    # Per frame pair (j, i): G = R_j^T R_i and u = R_j^T (t_i - t_j), so that the point in
    # target body coordinates is q = R_j^T (R_i p_bi + t_i - t_j) = G p_bi + u (F^2 small
    # products instead of three per edge).
    F = R_wb.shape[0]
    RT = R_wb.transpose(-1, -2)
    G_all = RT[:, None] @ R_wb[None, :]  # (F, F, 3, 3), [j, i] = R_j^T R_i
    u_all = (RT[:, None] @ (t_wb[None, :, :] - t_wb[:, None, :])[..., None])[..., 0]
    pair = dst * F + src
    G = G_all.reshape(F * F, 3, 3)[pair]
    q = (G @ p_bi[..., None])[..., 0] + u_all.reshape(F * F, 3)[pair]
    X_cj = (q - t_bc) @ R_bc  # R_bc^T (q - t_bc) row-wise
    z = X_cj[:, 2]
    in_front = z > min_depth
    zs = torch.where(in_front, z, torch.ones_like(z))
    iz = 1.0 / zs
    xn, yn = X_cj[:, 0] * iz, X_cj[:, 1] * iz
    pred = torch.stack([fx * xn + cx, fy * yn + cy], -1)
    zero = torch.zeros_like(iz)
    J_proj = torch.stack([
        torch.stack([fx * iz, zero, -fx * xn * iz], -1),
        torch.stack([zero, fy * iz, -fy * yn * iz], -1),
    ], -2)  # (E, 2, 3)
    A = J_proj @ R_bc.T  # d pred / d q  (E, 2, 3)
    BRi = A @ G  # d pred / d p_bi
    # Rows of M hat(x) are cross(M_row, x).
    cross = lambda M, x: torch.linalg.cross(M, x[:, None, :].expand_as(M), dim=-1)  # noqa: E731
    J_depth = (BRi @ (R_bc @ (-X_ci / d[:, None])[..., None]))
    J = torch.cat([-cross(BRi, p_bi), BRi, cross(A, q), -A, J_depth], -1)  # (E, 2, 13)
    width, height = image_bounds(intrinsics, image_size)
    in_view = ((pred[:, 0] > -margin) & (pred[:, 0] < width + margin)
               & (pred[:, 1] > -margin) & (pred[:, 1] < height + margin))
    valid = in_front & in_view & (src != dst) & torch.isfinite(pred).all(-1)
    residual = torch.where(valid[:, None], target_uv - pred, torch.zeros_like(pred))
    return EdgeLinearization(residual, J, valid)


@dataclass
class NormalEquations:
    """Dense GN system over per-frame blocks of size ``block`` and one scalar per patch.

    H_xx (n, n) with n = frames * block, H_xd (n, P), H_dd (P,) diagonal, g_x (n,), g_d (P,);
    the step solves H dx = g (g = J^T W r with r = target - prediction).
    """

    H_xx: torch.Tensor
    H_xd: torch.Tensor
    H_dd: torch.Tensor
    g_x: torch.Tensor
    g_d: torch.Tensor
    cost: torch.Tensor  # 0.5 * sum w r^2 over valid edges
    # When set, H_xd holds only these state rows (m, P), the others being zero: the pose rows
    # of the 15-dim keyframe states, which keeps the Schur complement 6/15 the size.
    xd_rows: torch.Tensor | None = None

    def to(self, dtype: torch.dtype) -> NormalEquations:
        """The same system cast to ``dtype`` (e.g. float64 for the solve of a float32 window)."""
        return NormalEquations(*(x.to(dtype) for x in (self.H_xx, self.H_xd, self.H_dd,
                                                        self.g_x, self.g_d, self.cost)),
                               xd_rows=self.xd_rows)

    def dense_H_xd(self) -> torch.Tensor:
        """H_xd over every state row (n, P)."""
        if self.xd_rows is None:
            return self.H_xd
        full = torch.zeros(self.g_x.shape[0], self.H_xd.shape[1], dtype=self.H_xd.dtype,
                           device=self.H_xd.device)
        return full.index_put((self.xd_rows,), self.H_xd)


@dataclass
class EdgeIndex:
    """The static index structure of the edges' normal equations, built once per window.

    Edges grouped by (source, target) frame pair and padded to the largest group: ``inverse``
    and ``rank`` place edge e at row ``rank[e]`` of group ``inverse[e]``; ``pi``/``pj`` are the
    pairs' frames, ``src``/``dst`` every edge's frames.
    """

    src: torch.Tensor
    dst: torch.Tensor
    inverse: torch.Tensor
    rank: torch.Tensor
    pi: torch.Tensor
    pj: torch.Tensor
    n_pairs: int
    max_group: int
    n_frames: int
    n_patches: int


def edge_index(patch_frame: torch.Tensor, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
               n_frames: int, n_patches: int) -> EdgeIndex:
    """Group the edges by frame pair (see ``EdgeIndex``); depends on the graph only."""
    F = n_frames
    src = patch_frame[edge_patch]
    dst = edge_dst
    pair = src * F + dst
    order = torch.argsort(pair, stable=True)
    uniq, inverse, counts = torch.unique(pair, return_inverse=True, return_counts=True)
    U, M = uniq.numel(), int(counts.max()) if counts.numel() else 0
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(order)
    rank[order] = torch.arange(order.numel(), device=order.device) - starts[inverse[order]]
    return EdgeIndex(src, dst, inverse, rank, uniq // F, uniq % F, U, M, F, n_patches)


@dataclass
class VisualBlocks:
    """Visual normal equations in per-frame blocks: H (F*F, 6, 6) with block (i, j) at
    i * F + j, g (F, 6), H_xd (F, P, 6), H_dd (P,), g_d (P,) and the cost."""

    Hb: torch.Tensor
    gb: torch.Tensor
    H_xd: torch.Tensor
    H_dd: torch.Tensor
    g_d: torch.Tensor
    cost: torch.Tensor


def visual_blocks(lin: EdgeLinearization, weight: torch.Tensor, edge_patch: torch.Tensor,
                  index: EdgeIndex) -> VisualBlocks:
    """Scatter the weighted edge terms into per-frame blocks (see ``VisualBlocks``)."""
    F, P = index.n_frames, index.n_patches
    w = weight * lin.valid[:, None].to(weight.dtype)  # (E, 2)
    src, dst = index.src, index.dst
    r = lin.residual
    dtype, device = r.dtype, r.device
    Jp, Jd = lin.J[..., :12], lin.J[..., 12]  # poses [src, dst] (E, 2, 12), depth (E, 2)
    # Pose blocks: edges grouped by (src, dst) pair, padded, one batched GEMM per pair (its
    # backward is a GEMM too; per-edge outer products are 4-6x slower to differentiate).
    U, M = index.n_pairs, index.max_group
    pos = (index.inverse, index.rank)
    pad = torch.zeros(U, M, 2, 12, dtype=dtype, device=device).index_put(pos, Jp)
    wpad = torch.zeros(U, M, 2, dtype=dtype, device=device).index_put(pos, w)
    A = pad.reshape(U, 2 * M, 12)
    H_pair = (A * wpad.reshape(U, 2 * M, 1)).transpose(1, 2) @ A  # (U, 12, 12)
    pi, pj = index.pi, index.pj
    Hb = torch.zeros(F * F, 6, 6, dtype=dtype, device=device)
    Hb = Hb.index_add(0, pi * F + pi, H_pair[:, :6, :6]).index_add(0, pj * F + pj,
                                                                   H_pair[:, 6:, 6:])
    Hb = Hb.index_add(0, pi * F + pj, H_pair[:, :6, 6:]).index_add(0, pj * F + pi,
                                                                   H_pair[:, 6:, :6])
    wr, wJd = w * r, w * Jd
    gl = Jp[:, 0] * wr[:, :1] + Jp[:, 1] * wr[:, 1:]  # (E, 12)
    gb = torch.zeros(F, 6, dtype=dtype, device=device).index_add(
        0, torch.cat([src, dst]), torch.cat([gl[:, :6], gl[:, 6:]]))
    hd = Jp[:, 0] * wJd[:, :1] + Jp[:, 1] * wJd[:, 1:]  # (E, 12)
    H_xd = torch.zeros(F * P, 6, dtype=dtype, device=device).index_add(
        0, torch.cat([src * P + edge_patch, dst * P + edge_patch]),
        torch.cat([hd[:, :6], hd[:, 6:]])).view(F, P, 6)
    Hdd = torch.zeros(P, dtype=dtype, device=device).index_add(0, edge_patch, (wJd * Jd).sum(1))
    gd = torch.zeros(P, dtype=dtype, device=device).index_add(0, edge_patch, (wJd * r).sum(1))
    cost = 0.5 * (w * r * r).sum()
    return VisualBlocks(Hb, gb, H_xd, Hdd, gd, cost)


def visual_normal_equations(
    lin: EdgeLinearization, weight: torch.Tensor, patch_frame: torch.Tensor,
    edge_patch: torch.Tensor, edge_dst: torch.Tensor, n_frames: int, n_patches: int,
    block: int = 6, index: EdgeIndex | None = None,
) -> NormalEquations:
    """Scatter the weighted edge terms into the normal equations (pose = first 6 of each block).

    ``index`` (``edge_index``) can be passed when the same graph is linearised repeatedly.
    """
    F, P = n_frames, n_patches
    if index is None:
        index = edge_index(patch_frame, edge_patch, edge_dst, F, P)
    vb = visual_blocks(lin, weight, edge_patch, index)
    Hb, gb, H_xd = vb.Hb, vb.gb, vb.H_xd
    if block != 6:  # embed the pose rows/columns into the per-keyframe state blocks
        e = block - 6
        Hb = torch.nn.functional.pad(Hb, (0, e, 0, e))
        gb = torch.nn.functional.pad(gb, (0, e))
        H_xd = torch.nn.functional.pad(H_xd, (0, e))
    n = F * block
    H_xx = Hb.view(F, F, block, block).permute(0, 2, 1, 3).reshape(n, n)
    H_xx = 0.5 * (H_xx + H_xx.T)
    H_xd = H_xd.permute(0, 2, 1).reshape(n, P)
    return NormalEquations(H_xx, H_xd, vb.H_dd, gb.reshape(n), vb.g_d, vb.cost)
