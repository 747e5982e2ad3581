"""A ground-truth front end for synthetic sequences: exact matches from true depth and poses.

It fills the same edge interface as the learned and KLT front ends, so the tracking loop can be
tested (and its accuracy ceiling measured) independently of any matcher.
"""

from __future__ import annotations

import numpy as np
import torch

from avio.data.pose_interp import nearest_rows
from avio.data.sequence import Sequence
from avio.errors import GroundTruthError
from avio.frontend.edges import EdgeSet, PatchSet
from avio.geometry.projection import reproject

MAX_POSE_DT_NS = 1_000_000


class OracleFrontend:
    """Exact correspondences (confidence ``confidence``) from a sequence's depth and poses."""

    name = "oracle"
    confidence_power = 1.0

    def __init__(self, seq: Sequence, confidence: float = 0.9, margin_px: int = 8) -> None:
        gt = seq.groundtruth
        if gt is None or not seq.has_depth:
            raise GroundTruthError(seq.path, "the oracle front end needs ground truth and depth")
        idx = nearest_rows(gt.t_ns, seq.frame_times_ns)
        if np.abs(gt.t_ns[idx] - seq.frame_times_ns).max() > MAX_POSE_DT_NS:
            raise GroundTruthError(seq.path, "no ground-truth pose within 1 ms of every frame")
        self.seq = seq
        self.R = torch.from_numpy(gt.R_wb[idx]).double()
        self.t = torch.from_numpy(gt.p_wb[idx]).double()
        self.K = torch.as_tensor(seq.camera.intrinsics, dtype=torch.float64)
        self.T_bc = torch.as_tensor(seq.T_bc, dtype=torch.float64)
        self.conf = confidence
        self.margin = margin_px
        self.depth: dict[int, np.ndarray] = {}

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        depth = self.seq.frame(int(frame_id)).depth
        if depth is None:
            raise GroundTruthError(self.seq.path, f"frame {frame_id} has no depth")
        self.depth[int(frame_id)] = depth

    def remove_frame(self, frame_id: int) -> None:
        self.depth.pop(int(frame_id), None)

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        """Uniformly random pixels with valid depth, away from the border."""
        d = self.depth[int(frame_id)]
        h, w = d.shape
        m = self.margin
        ok = np.zeros_like(d, dtype=bool)
        ok[m:h - m, m:w - m] = d[m:h - m, m:w - m] > 0
        cand = torch.from_numpy(np.flatnonzero(ok))
        pick = cand[torch.randperm(cand.numel(), generator=generator)[:n]]
        return torch.stack([(pick % w).double(), (pick // w).double()], -1)

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        src = patches.frame[edge_patch]
        uv = patches.uv[edge_patch].double()
        z = torch.tensor([float(self.depth[int(f)][int(round(float(v))), int(round(float(u)))])
                          for f, (u, v) in zip(src.tolist(), uv.tolist(), strict=True)],
                         dtype=torch.float64)
        target, _ = reproject(self.R, self.t, self.T_bc, self.K, uv, 1.0 / z, src, edge_dst)
        conf = torch.full_like(target, self.conf)
        dtype = init_uv.dtype
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, target.to(dtype), conf.to(dtype))
