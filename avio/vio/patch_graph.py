"""The sliding window's bookkeeping: frames with poses, patches with inverse depths, edges.

Frames are kept in time order; poses are body poses T_wb (float64). A patch lives in its source
frame and dies with it. Edges link every patch to every other frame of the window (DPVO's
all-pairs graph, bounded by the window); the solver sees window-local frame indices, the front
end the caller's frame ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from avio.errors import ArgumentError
from avio.geometry.projection import reproject


@dataclass
class Edges:
    """Edges of the window: patch index, target frame (local index and id), reprojection."""

    patch: torch.Tensor  # (E,) long
    dst_local: torch.Tensor  # (E,) long
    dst_id: torch.Tensor  # (E,) long
    init_uv: torch.Tensor  # (E,2) current reprojection, full-resolution pixels

    def __len__(self) -> int:
        return int(self.patch.shape[0])


class PatchGraph:
    """Frames (ids, times, poses) and their patches (centre pixel, inverse depth)."""

    def __init__(self) -> None:
        self.frame_ids: list[int] = []
        self.t_ns: list[int] = []
        self.R = torch.zeros(0, 3, 3, dtype=torch.float64)
        self.t = torch.zeros(0, 3, dtype=torch.float64)
        self.patch_frame = torch.zeros(0, dtype=torch.long)  # frame id (not local index)
        self.patch_uv = torch.zeros(0, 2, dtype=torch.float64)
        self.inv_depth = torch.zeros(0, dtype=torch.float64)

    def __len__(self) -> int:
        return len(self.frame_ids)

    @property
    def n_patches(self) -> int:
        return int(self.patch_frame.shape[0])

    def pose_map(self) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """Frame id -> current pose (R_wb, t_wb) of every window frame."""
        return {fid: (self.R[k], self.t[k]) for k, fid in enumerate(self.frame_ids)}

    def local_index(self, frame_id: int) -> int:
        """Position of ``frame_id`` in the window."""
        return self.frame_ids.index(int(frame_id))

    def add_frame(self, frame_id: int, t_ns: int, R: torch.Tensor, t: torch.Tensor) -> None:
        """Append a frame (newest) with its initial pose."""
        if self.frame_ids and int(t_ns) <= self.t_ns[-1]:
            raise ArgumentError(f"frame time {t_ns} ns is not after the previous "
                                f"{self.t_ns[-1]} ns")
        self.frame_ids.append(int(frame_id))
        self.t_ns.append(int(t_ns))
        self.R = torch.cat([self.R, R.reshape(1, 3, 3).double()])
        self.t = torch.cat([self.t, t.reshape(1, 3).double()])

    def add_patches(self, frame_id: int, uv: torch.Tensor, inv_depth: torch.Tensor) -> None:
        """Patches (n,2) with inverse depths (n,) in frame ``frame_id``."""
        n = uv.shape[0]
        self.patch_frame = torch.cat([self.patch_frame, torch.full((n,), int(frame_id))])
        self.patch_uv = torch.cat([self.patch_uv, uv.double()])
        self.inv_depth = torch.cat([self.inv_depth, inv_depth.double().reshape(n)])

    def remove_frame(self, frame_id: int) -> None:
        """Drop a frame, its pose and its patches."""
        k = self.local_index(frame_id)
        keep = torch.ones(len(self), dtype=torch.bool)
        keep[k] = False
        del self.frame_ids[k], self.t_ns[k]
        self.R, self.t = self.R[keep], self.t[keep]
        pk = self.patch_frame != int(frame_id)
        self.patch_frame, self.patch_uv = self.patch_frame[pk], self.patch_uv[pk]
        self.inv_depth = self.inv_depth[pk]

    def patch_local_frame(self) -> torch.Tensor:
        """Window-local source index of every patch."""
        if not self.frame_ids:
            if self.patch_frame.numel():
                raise ArgumentError("a patch belongs to a frame that is not in the window")
            return torch.zeros(0, dtype=torch.long)
        ids = torch.tensor(self.frame_ids, dtype=torch.long)
        top = max(int(ids.max()), int(self.patch_frame.max()) if self.patch_frame.numel() else 0)
        lut = torch.full((top + 1,), -1, dtype=torch.long)
        lut[ids] = torch.arange(ids.numel())
        local = lut[self.patch_frame]
        if bool((local < 0).any()):
            raise ArgumentError("a patch belongs to a frame that is not in the window")
        return local

    def patches_of(self, frame_ids: list[int]) -> torch.Tensor:
        """Indices of the patches whose source is one of ``frame_ids``."""
        ids = torch.tensor(frame_ids, dtype=torch.long)
        return torch.isin(self.patch_frame, ids).nonzero(as_tuple=True)[0]

    def reproject(self, patch: torch.Tensor, dst_local: torch.Tensor, intrinsics: torch.Tensor,
                  T_bc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pixels (E,2) of patches ``patch`` in window frames ``dst_local``, and in-front mask."""
        src = self.patch_local_frame()[patch]
        return reproject(self.R, self.t, T_bc, intrinsics, self.patch_uv[patch],
                         self.inv_depth[patch], src, dst_local)

    def edges(self, intrinsics: torch.Tensor, T_bc: torch.Tensor, size: tuple[int, int],
              margin_px: float, max_frame_gap: int | None = None,
              thin_beyond: int | None = None) -> Edges:
        """Every patch to every other window frame (within ``max_frame_gap`` positions; beyond
        ``thin_beyond`` positions every other one), kept where the current reprojection is in
        front and inside the image +- margin."""
        n_f, n_p = len(self), self.n_patches
        src = self.patch_local_frame()
        patch = torch.arange(n_p).repeat_interleave(n_f)
        dst = torch.arange(n_f).repeat(n_p)
        gap = (src[patch] - dst).abs()  # window positions between a patch's frame and dst
        keep = gap != 0
        if max_frame_gap is not None:
            keep &= gap <= max_frame_gap
        if thin_beyond is not None:
            keep &= (gap <= thin_beyond) | ((gap - thin_beyond) % 2 == 0)
        patch, dst = patch[keep], dst[keep]
        uv, front = self.reproject(patch, dst, intrinsics, T_bc)
        w, h = size
        inside = ((uv[:, 0] > -margin_px) & (uv[:, 0] < w - 1 + margin_px)
                  & (uv[:, 1] > -margin_px) & (uv[:, 1] < h - 1 + margin_px))
        ok = front & inside & torch.isfinite(uv).all(-1)
        ids = torch.tensor(self.frame_ids, dtype=torch.long)
        return Edges(patch[ok], dst[ok], ids[dst[ok]], uv[ok])

    def mean_flow(self, a: int, b: int, intrinsics: torch.Tensor, T_bc: torch.Tensor) -> float:
        """Mean pixel motion of frame ``a``'s patches reprojected into frame ``b`` (local idx),
        the DPVO keyframe criterion; inf when frame ``a`` has no patch in front of ``b``."""
        patch = (self.patch_local_frame() == a).nonzero(as_tuple=True)[0]
        if patch.numel() == 0:
            return float("inf")
        uv, front = self.reproject(patch, torch.full_like(patch, b), intrinsics, T_bc)
        if not bool(front.any()):
            return float("inf")
        return float((uv[front] - self.patch_uv[patch][front]).norm(dim=-1).mean())
