"""Front ends that bound what a better correspondence predictor could give (analysis only).

Both wrap another front end, keep its patches and confidences and change only its targets:
``LucasKanadeTargets`` refines them photometrically on the full-resolution images (the best a
photometric teacher could hand over), ``TrueTargets`` replaces them by the exact reprojection
from the sequence's depth and poses (a perfect matcher; synthetic sequences only). Tracking
with them measures the ceiling of visual adaptation without training anything.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from avio.data.sequence import Sequence
from avio.errors import ArgumentError
from avio.frontend.edges import EdgeSet, Frontend, PatchSet
from avio.frontend.oracle import OracleFrontend

_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


class _TargetWrapper:
    """Delegates the front-end protocol (and any other attribute) to ``inner``."""

    def __init__(self, inner: Frontend, suffix: str) -> None:
        self.inner = inner
        self.name = f"{inner.name}+{suffix}"
        self.confidence_power = inner.confidence_power

    def __getattr__(self, attr: str) -> object:
        if attr == "inner":  # not yet set (copy, unpickling): no recursion
            raise AttributeError(attr)
        if attr.startswith("predict_"):  # the learner's paths would bypass the new targets
            raise ArgumentError(f"{type(self).__name__} is for frozen tracking: no {attr}")
        return getattr(self.inner, attr)

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.inner.add_frame(frame_id, image)

    def remove_frame(self, frame_id: int) -> None:
        self.inner.remove_frame(frame_id)

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        return self.inner.select_patches(frame_id, n, generator)

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor, **kwargs: object) -> EdgeSet:
        es = self.inner.predict(patches, edge_patch, edge_dst, init_uv, **kwargs)
        if len(es) == 0:
            return es
        target = self._targets(es).to(es.target_uv.dtype)
        return EdgeSet(es.patches, es.edge_patch, es.edge_dst, es.init_uv, target,
                       es.confidence)

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        raise NotImplementedError


class LucasKanadeTargets(_TargetWrapper):
    """``inner``'s targets refined by pyramidal Lucas-Kanade (``window`` px, ``levels`` extra
    pyramid levels, started at the target); a refinement that fails or moves the target more
    than ``max_move_px`` on either axis keeps the inner target."""

    def __init__(self, inner: Frontend, window: int = 21, levels: int = 1,
                 max_move_px: float = 4.0) -> None:
        if window < 3 or window % 2 == 0 or levels < 0 or not max_move_px > 0:
            raise ArgumentError(f"Lucas-Kanade needs an odd window >= 3, levels >= 0 and "
                                f"max_move_px > 0, got {window}, {levels}, {max_move_px}")
        super().__init__(inner, "lk")
        self.window, self.levels, self.max_move_px = window, levels, max_move_px
        self.images: dict[int, np.ndarray] = {}
        self.moved_px: list[float] = []  # median move of each call's refined targets

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.inner.add_frame(frame_id, image)
        self.images[int(frame_id)] = np.ascontiguousarray(image)

    def remove_frame(self, frame_id: int) -> None:
        self.inner.remove_frame(frame_id)
        self.images.pop(int(frame_id), None)

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        src = es.edge_src.numpy()
        dst = es.edge_dst.numpy()
        uv0 = es.patches.uv[es.edge_patch].numpy().astype(np.float32)
        tgt = es.target_uv.detach().numpy().astype(np.float64)
        out = tgt.copy()
        for s, d in {(int(a), int(b)) for a, b in zip(src, dst, strict=True)}:
            m = np.nonzero((src == s) & (dst == d))[0]
            p1 = tgt[m].astype(np.float32).reshape(-1, 1, 2)
            p1, ok, _ = cv2.calcOpticalFlowPyrLK(
                self.images[s], self.images[d], uv0[m].reshape(-1, 1, 2), p1.copy(),
                winSize=(self.window, self.window), maxLevel=self.levels,
                criteria=_LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
            p1 = p1.reshape(-1, 2).astype(np.float64)
            keep = (ok.reshape(-1) == 1) & np.isfinite(p1).all(-1) \
                & (np.abs(p1 - tgt[m]).max(-1) < self.max_move_px)
            out[m[keep]] = p1[keep]
        self.moved_px.append(float(np.median(np.linalg.norm(out - tgt, axis=-1))))
        return torch.from_numpy(out)


class TrueTargets(_TargetWrapper):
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
