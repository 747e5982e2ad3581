"""One example of the front-end task, shared by pre-training and evaluation.

From a clip with ground-truth depth and body poses (``flow_data.Clip``): patches sampled per
frame (gradient-biased and random, on pixels with depth), every patch linked to every other
frame, the ground-truth match of each edge and whether it is visible, and an initial state
(poses of frames >= ``n_fixed``, inverse depths) perturbed within ``Perturbation``.
``TrainSettings`` is the per-step recipe: ``avio.learning.pretrain`` trains on these problems,
``avio.eval.frontend`` scores front ends on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from avio.errors import require
from avio.geometry import so3
from avio.geometry.projection import reproject_with_depth
from avio.learning.encoder import STRIDE
from avio.learning.flow_data import Clip
from avio.learning.patchify import select_centers


@dataclass(frozen=True)
class Perturbation:
    """Upper bounds of the initial-state noise; each clip draws its own scale in [0, bound]."""

    rot_deg: float = 1.5
    trans_m: float = 0.08
    log_inv_depth: float = 0.3

    def __post_init__(self) -> None:
        for name in ("rot_deg", "trans_m", "log_inv_depth"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrainSettings:
    """Per-step recipe: unrolled updates, BA on/off, loss weights, patch mix."""

    n_updates: int = 3
    use_ba: bool = True
    ba_iters: int = 2
    n_fixed: int = 2  # exact, fixed poses (gauge and monocular scale)
    pose_weight: float = 10.0
    conf_weight: float = 1.0
    max_init_epe_px: float = 24.0
    loss_clamp_px: float = 32.0
    loss_clamp_rad: float = 0.2
    loss_clamp_m: float = 0.5
    gradient_fraction: float = 0.67
    perturbation: Perturbation = Perturbation()

    def __post_init__(self) -> None:
        require(self.n_updates >= 1, f"n_updates must be >= 1, got {self.n_updates}")
        require(self.ba_iters >= 0, f"ba_iters must be >= 0, got {self.ba_iters}")
        require(self.n_fixed >= 1, f"n_fixed must be >= 1 (the gauge), got {self.n_fixed}")
        for name in ("pose_weight", "conf_weight"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_init_epe_px", "loss_clamp_px", "loss_clamp_rad", "loss_clamp_m"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        require(0.0 <= self.gradient_fraction <= 1.0,
               f"gradient_fraction must lie in [0, 1], got {self.gradient_fraction}")


def sample_depth(depth: torch.Tensor, frame: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Nearest-pixel depth (N,) of frames ``frame`` at pixels ``uv`` (N,2); 0 outside."""
    h, w = depth.shape[-2:]
    u, v = uv[:, 0].round().long(), uv[:, 1].round().long()
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = depth[frame, v.clamp(0, h - 1), u.clamp(0, w - 1)]
    return torch.where(inside, out, torch.zeros_like(out))


def true_matches(depth: torch.Tensor, R_wb: torch.Tensor, t_wb: torch.Tensor,
                 T_bc: torch.Tensor, intrinsics: torch.Tensor, uv: torch.Tensor,
                 inv_depth: torch.Tensor, src: torch.Tensor, dst: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth targets (E,2) of source pixels ``uv`` with their true inverse depths, from
    frames ``src`` into ``dst`` (indices of ``depth`` (F,H,W) and the poses); and which are
    valid: in front of the target camera, inside its image and not occluded there (its depth
    map sees the point: depth < 1.05 x the map's + 5 cm)."""
    h, w = depth.shape[-2:]
    gt_uv, front, z = reproject_with_depth(R_wb, t_wb, T_bc, intrinsics, uv, inv_depth, src,
                                           dst)
    inside = ((gt_uv[:, 0] >= 0) & (gt_uv[:, 0] <= w - 1)
              & (gt_uv[:, 1] >= 0) & (gt_uv[:, 1] <= h - 1))
    z_seen = sample_depth(depth, dst, gt_uv)
    visible = (z_seen > 0) & (z < 1.05 * z_seen + 0.05)
    return gt_uv, front & inside & visible


@dataclass
class EdgeProblem:
    """Patches, all-pairs edges, ground truth and the perturbed initial state of one clip."""

    patch_frame: torch.Tensor
    centers: torch.Tensor  # feature px
    patch_uv: torch.Tensor  # image px
    inv_depth_gt: torch.Tensor
    edge_patch: torch.Tensor
    edge_dst: torch.Tensor
    gt_uv: torch.Tensor
    gt_valid: torch.Tensor
    R0: torch.Tensor
    t0: torch.Tensor
    d0: torch.Tensor


def build_problem(clip: Clip, score: torch.Tensor, patches_per_frame: int,
                  settings: TrainSettings, gen: torch.Generator) -> EdgeProblem:
    """Sample patches with valid depth, build edges, ground truth and a perturbed state."""
    n_frames, h, w = clip.images.shape
    dfeat = clip.depth[:, ::STRIDE, ::STRIDE][:, : score.shape[1], : score.shape[2]]
    n_grad = int(round(settings.gradient_fraction * patches_per_frame))
    centers, frames = [], []
    for f in range(n_frames):
        valid = dfeat[f] > 0.05
        c_g = select_centers(score[f], n_grad, "gradient", gen, valid)
        taken = torch.zeros_like(valid)
        taken[c_g[:, 1].long(), c_g[:, 0].long()] = True
        c_r = select_centers(score[f], patches_per_frame - n_grad, "random", gen, valid & ~taken)
        centers.append(torch.cat([c_g, c_r]))
        frames.append(torch.full((patches_per_frame,), f, dtype=torch.long))
    centers, patch_frame = torch.cat(centers), torch.cat(frames)
    patch_uv = centers * STRIDE
    inv_depth_gt = 1.0 / sample_depth(clip.depth, patch_frame, patch_uv)
    n_p = centers.shape[0]
    edge_patch = torch.arange(n_p).repeat_interleave(n_frames)
    edge_dst = torch.arange(n_frames).repeat(n_p)
    keep = edge_dst != patch_frame[edge_patch]
    edge_patch, edge_dst = edge_patch[keep], edge_dst[keep]
    src = patch_frame[edge_patch]
    K, T_bc = clip.intrinsics, clip.T_bc
    gt_uv, gt_valid = true_matches(clip.depth, clip.R_wb, clip.t_wb, T_bc, K,
                                   patch_uv[edge_patch], inv_depth_gt[edge_patch], src,
                                   edge_dst)
    # perturbed initial state, the first n_fixed frames exact (the gauge and the scale)
    p = settings.perturbation
    s = torch.rand(3, generator=gen)
    rvec = torch.randn(n_frames, 3, generator=gen) * (s[0] * p.rot_deg * torch.pi / 180)
    tvec = torch.randn(n_frames, 3, generator=gen) * (s[1] * p.trans_m)
    rvec[: settings.n_fixed] = 0.0
    tvec[: settings.n_fixed] = 0.0
    R0 = clip.R_wb @ so3.exp(rvec)
    t0 = clip.t_wb + tvec
    d0 = inv_depth_gt * torch.exp(torch.randn(n_p, generator=gen) * (s[2] * p.log_inv_depth))
    return EdgeProblem(patch_frame, centers, patch_uv, inv_depth_gt, edge_patch, edge_dst,
                       gt_uv, gt_valid, R0, t0, d0)
