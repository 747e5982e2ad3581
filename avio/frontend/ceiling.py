"""Front ends that bound what a better correspondence predictor could give (analysis only).

Both wrap another front end, keep its patches and confidences and change only its targets:
``LucasKanadeTargets`` refines them photometrically on the full-resolution images (the best a
photometric teacher could hand over; ``normalise`` on contrast-normalised images, which a
lighting or exposure change does not bias), ``TrueTargets`` replaces them by the exact reprojection
from the sequence's depth and poses (a perfect matcher; synthetic sequences only). Tracking
with them measures the ceiling of visual adaptation without training anything.
"""

from __future__ import annotations

import numpy as np
import torch

from avio.data.sequence import Sequence
from avio.errors import ArgumentError
from avio.frontend.edges import EdgeSet, Frontend, TargetWrapper
from avio.frontend.oracle import OracleFrontend
from avio.learning.gate import local_contrast
from avio.learning.lucas_kanade import track_edges


class LucasKanadeTargets(TargetWrapper):
    """``inner``'s targets refined by pyramidal Lucas-Kanade (``window`` px, ``levels`` extra
    pyramid levels, started at the target); a refinement that fails or moves the target more
    than ``max_move_px`` on either axis keeps the inner target."""

    def __init__(self, inner: Frontend, window: int = 21, levels: int = 1,
                 max_move_px: float = 4.0, normalise: bool = False) -> None:
        if window < 3 or window % 2 == 0 or levels < 0 or not max_move_px > 0:
            raise ArgumentError(f"Lucas-Kanade needs an odd window >= 3, levels >= 0 and "
                                f"max_move_px > 0, got {window}, {levels}, {max_move_px}")
        super().__init__(inner, "lkn" if normalise else "lk")
        self.window, self.levels, self.max_move_px = window, levels, max_move_px
        self.normalise = normalise  # LK on contrast-normalised images (local_contrast)
        self.images: dict[int, np.ndarray] = {}
        self.moved_px: list[float] = []  # median move of each call's refined targets

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.inner.add_frame(frame_id, image)
        self.images[int(frame_id)] = (local_contrast(image) if self.normalise
                                      else np.ascontiguousarray(image))

    def remove_frame(self, frame_id: int) -> None:
        self.inner.remove_frame(frame_id)
        self.images.pop(int(frame_id), None)

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        tgt = es.target_uv.detach().numpy().astype(np.float64)
        r = track_edges(self.images, es.edge_src.numpy(), es.edge_dst.numpy(),
                        es.patches.uv[es.edge_patch].numpy(), tgt, self.window, self.levels)
        keep = r.ok & (np.abs(r.uv - tgt).max(-1) < self.max_move_px)
        out = np.where(keep[:, None], r.uv, tgt)
        self.moved_px.append(float(np.median(np.linalg.norm(out - tgt, axis=-1))))
        return torch.from_numpy(out)


class TrueTargets(TargetWrapper):
    """``inner``'s patches and confidences with the exact targets of ``seq``'s depth and
    ground-truth poses (GroundTruthError without them)."""

    def __init__(self, inner: Frontend, seq: Sequence) -> None:
        super().__init__(inner, "true")
        self.oracle = OracleFrontend(seq)

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.inner.add_frame(frame_id, image)
        self.oracle.add_frame(frame_id, image)

    def remove_frame(self, frame_id: int) -> None:
        self.inner.remove_frame(frame_id)
        self.oracle.remove_frame(frame_id)

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        return self.oracle.predict(es.patches, es.edge_patch, es.edge_dst, es.init_uv).target_uv
