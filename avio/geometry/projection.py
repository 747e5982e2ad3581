"""Patch reprojection in torch: a pixel with inverse depth in a source frame, seen from a target.

Both solvers and the learning losses use this one definition (docs/conventions.md, residual r_v):
X_c_src = (u, v, 1)-ray / inv_depth, then T_c_dst^-1 T_c_src X, then pinhole projection.
Camera poses are T_wc = T_wb T_bc. ``MIN_DEPTH`` and ``MARGIN_PX`` say when an edge counts in the
solvers (the torch replica and the C++ kernel behind the GTSAM factors read the same values).
"""

from __future__ import annotations

import torch

MIN_DEPTH = 0.1  # metres in front of the target camera for an edge to count
MARGIN_PX = 64.0  # pixels outside the image that still count as in view


def camera_poses(R_wb: torch.Tensor, t_wb: torch.Tensor, T_bc: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Body poses (F,3,3), (F,3) and extrinsic T_bc (4,4) -> camera poses R_wc, t_wc."""
    R_bc, t_bc = T_bc[:3, :3], T_bc[:3, 3]
    return R_wb @ R_bc, (R_wb @ t_bc) + t_wb


def backproject(uv: torch.Tensor, inv_depth: torch.Tensor, intrinsics: torch.Tensor
                ) -> torch.Tensor:
    """Pixels (..., 2) with inverse depth (...) -> camera-frame points (..., 3) scaled by 1/d.

    Returned as the homogeneous point (x, y, 1, d) divided out: X = (x/d, y/d, 1/d).
    """
    fx, fy, cx, cy = intrinsics.unbind(-1)
    x = (uv[..., 0] - cx) / fx
    y = (uv[..., 1] - cy) / fy
    z = torch.ones_like(x)
    return torch.stack([x, y, z], -1) / inv_depth[..., None]


def project(X: torch.Tensor, intrinsics: torch.Tensor, min_depth: float = 1e-3
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera-frame points (..., 3) -> pixels (..., 2) and a validity mask (in front)."""
    fx, fy, cx, cy = intrinsics.unbind(-1)
    z = X[..., 2]
    valid = z > min_depth
    zs = torch.where(valid, z, torch.ones_like(z))
    u = fx * X[..., 0] / zs + cx
    v = fy * X[..., 1] / zs + cy
    return torch.stack([u, v], -1), valid


def reproject(
    R_wb: torch.Tensor,
    t_wb: torch.Tensor,
    T_bc: torch.Tensor,
    intrinsics: torch.Tensor,
    uv_src: torch.Tensor,
    inv_depth: torch.Tensor,
    src: torch.Tensor,
    dst: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reproject edge sources (E,2) with inverse depths (E,) from frames ``src`` into ``dst``.

    Returns pixels (E, 2) in the target frames and a mask of points in front of the target.
    """
    uv, front, _ = reproject_with_depth(R_wb, t_wb, T_bc, intrinsics, uv_src, inv_depth, src, dst)
    return uv, front


def reproject_with_depth(
    R_wb: torch.Tensor,
    t_wb: torch.Tensor,
    T_bc: torch.Tensor,
    intrinsics: torch.Tensor,
    uv_src: torch.Tensor,
    inv_depth: torch.Tensor,
    src: torch.Tensor,
    dst: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``reproject``, and also the depth (E,) of each point in its target camera."""
    R_wc, t_wc = camera_poses(R_wb, t_wb, T_bc)
    X_src = backproject(uv_src, inv_depth, intrinsics)
    X_w = (R_wc[src] @ X_src[..., None])[..., 0] + t_wc[src]
    X_dst = (R_wc[dst].transpose(-1, -2) @ (X_w - t_wc[dst])[..., None])[..., 0]
    uv, front = project(X_dst, intrinsics)
    return uv, front, X_dst[..., 2]
