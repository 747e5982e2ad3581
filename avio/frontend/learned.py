"""The learned front end on a window: encode frames once, predict edges on demand.

Images come in at full resolution; the network sees them at a working size no larger than
``max_input_size`` (default: the weights' ``input_width x input_height``): larger images are
shrunk (INTER_AREA, aspect kept), smaller ones are used as they are, never enlarged (either way
rounded to multiples of 8, which the encoder needs). All coordinates crossing this interface
are full-resolution pixels. Each ``predict`` call is independent of the previous ones (no hidden
state); ``iterations > 1`` re-reads the correlation at the previous call's targets (what the
VIO loop does between Gauss-Newton steps, minus the solver).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from avio.frontend.edges import EdgeSet, PatchSet
from avio.learning.checkpoint import default_weights_path, load_frontend
from avio.learning.encoder import STRIDE, normalize_image
from avio.learning.frontend_net import FrameFeatures, FrontendNet
from avio.learning.patchify import gradient_score, select_centers

CONF_EPS = 1e-4


class LearnedFrontend:
    """Wraps :class:`FrontendNet` with per-frame feature caching and pixel-scale conversion."""

    name = "learned"
    # the network's confidences span a narrow range (median ~0.83, 90th percentile ~0.92) while
    # ranking errors well; cubing them as solver weights separates good from bad matches
    # (README, "Sharper confidence weights")
    confidence_power = 3.0

    def __init__(self, net: FrontendNet | None = None, weights: str | Path | None = None,
                 image_size: tuple[int, int] | None = None, iterations: int = 1,
                 max_input_size: tuple[int, int] | None = None) -> None:
        self.net = net if net is not None else load_frontend(weights or default_weights_path())
        self.net.eval()
        cfg = self.net.config
        self.max_input_size = tuple(max_input_size or (cfg.input_width, cfg.input_height))
        if min(self.max_input_size) < 4 * STRIDE:
            raise ValueError(f"max_input_size {self.max_input_size} is too small")
        self.image_size: tuple[int, int] | None = None
        self.input_size: tuple[int, int] | None = None
        if image_size is not None:
            self._set_image_size(tuple(image_size))
        self.iterations = iterations
        self.feats: dict[int, tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]] = {}

    def _set_image_size(self, size: tuple[int, int]) -> None:
        """Fix the full-resolution size and the working size the network sees."""
        w, h = size
        f = min(1.0, self.max_input_size[0] / w, self.max_input_size[1] / h)
        self.image_size = (int(w), int(h))
        self.input_size = (max(16, 8 * round(w * f / 8)), max(16, 8 * round(h * f / 8)))

    def _scale(self) -> torch.Tensor:
        """Feature pixels per full-resolution pixel along (u, v)."""
        if self.image_size is None or self.input_size is None:
            raise ValueError("no frame added yet (image size unknown)")
        w, h = self.image_size
        return torch.tensor([self.input_size[0] / w / STRIDE, self.input_size[1] / h / STRIDE])

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"expected a grey uint8 image, got {image.dtype} {image.shape}")
        size = (image.shape[1], image.shape[0])
        if self.image_size is None or (not self.feats and size != self.image_size):
            self._set_image_size(size)  # a new sequence may have another size
        elif size != self.image_size:
            raise ValueError(f"frame size {size} differs from {self.image_size}")
        if size != self.input_size:
            image = cv2.resize(image, self.input_size, interpolation=cv2.INTER_AREA)
        x = torch.from_numpy(np.ascontiguousarray(image))[None]
        with torch.no_grad():
            f = self.net.encode(x)
            score = gradient_score(normalize_image(x))[0]
        self.feats[int(frame_id)] = ([p[0] for p in f.pyramid], f.context[0], score)

    def remove_frame(self, frame_id: int) -> None:
        self.feats.pop(int(frame_id), None)

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        """Gradient-biased patch centres (n,2) in full-resolution pixels."""
        score = self.feats[int(frame_id)][2]
        centers = select_centers(score, n, "gradient", generator)
        return centers / self._scale()

    def _stack(self, ids: list[int]) -> FrameFeatures:
        missing = [i for i in ids if i not in self.feats]
        if missing:
            raise KeyError(f"frames {missing} were never added")
        levels = len(self.feats[ids[0]][0])
        pyr = [torch.stack([self.feats[i][0][lv] for i in ids]) for lv in range(levels)]
        return FrameFeatures(pyr, torch.stack([self.feats[i][1] for i in ids]))

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor, iterations: int | None = None) -> EdgeSet:
        iters = self.iterations if iterations is None else iterations
        ids = sorted(set(patches.frame.tolist()) | set(edge_dst.tolist()))
        local = {fid: k for k, fid in enumerate(ids)}
        to_local = torch.tensor([local.get(i, -1) for i in range(max(ids) + 1)])
        pf, dst = to_local[patches.frame], to_local[edge_dst]
        s = self._scale()
        with torch.no_grad():
            feats = self._stack(ids)
            gmap, ctx = self.net.patch_features(feats, pf, patches.uv.float() * s)
            coords = init_uv.float() * s
            conf = torch.full_like(coords, 0.5)
            for _ in range(iters):
                delta, conf = self.net.predict(feats, gmap, ctx, pf, edge_patch, dst, coords)
                coords = coords + delta
        conf = conf.clamp(CONF_EPS, 1 - CONF_EPS)
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, (coords / s).to(init_uv.dtype),
                       conf.to(init_uv.dtype))
