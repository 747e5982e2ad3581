"""A small learned stage after the correspondence predictor: full-resolution photometric
refinement whose acceptance is learned online.

The network matches on quarter-resolution features; Lucas-Kanade on the full-resolution images
resolves sub-pixel motion it cannot (docs/online_learning.md, "Ceilings of Table 3"), but helps
on some sequences and hurts on others. The refiner moves each target towards its LK refinement
by ``alpha = sigmoid(w . f + b)`` of a few per-edge features (how far LK moved it, LK's
residual, its forward-backward distance, the network's confidence). It starts nearly closed
(``alpha`` about 0.05), has five parameters, and is what online learning adapts while the
network stays exactly the pre-trained one: forgetting is bounded by construction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from avio.errors import WeightsError
from avio.learning.lucas_kanade import track_edges
from avio.learning.module_file import load_weights, meta_path, read_meta, save_module

FEATURES = ("move", "lk_error", "fb_error", "confidence")
META_FORMAT = "avio-refiner-1"


class PhotometricRefiner(nn.Module):
    """Blend weight of each edge's LK refinement (see the module doc)."""

    def __init__(self, init_bias: float = -3.0, window: int = 21, levels: int = 1,
                 max_move_px: float = 4.0, normalise: bool = True) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(len(FEATURES)))
        self.bias = nn.Parameter(torch.tensor(float(init_bias)))
        self.window, self.levels, self.max_move_px = window, levels, max_move_px
        # LK on contrast-normalised images (avio.learning.gate.local_contrast): lighting and
        # exposure changes do not bias it (docs/online_learning.md, "A safety gate")
        self.normalise = normalise

    def features(self, images: dict[int, np.ndarray], src: np.ndarray, dst: np.ndarray,
                 uv0: np.ndarray, target: np.ndarray, confidence: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """LK from each edge's network ``target`` (E,2) on the full-resolution images: the
        refined targets (E,2), the features (E,4) and which refinements are usable (E,):
        converged, within ``max_move_px`` on both axes and back within 1 px (numpy)."""
        r = track_edges(images, src, dst, uv0, target, self.window, self.levels, backward=True)
        move = np.abs(r.uv - target).max(-1)
        ok = r.ok & (move < self.max_move_px) & (r.fb_px < 1.0)
        f = np.stack([move / self.max_move_px, np.minimum(r.error, 32.0) / 16.0,
                      np.minimum(r.fb_px, 1.0), confidence.mean(-1)], -1)
        return (np.where(ok[:, None], r.uv, target), np.where(ok[:, None], f, 0.0), ok)

    def alpha(self, feats: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """(E,) blend weights, 0 where the refinement is unusable."""
        return torch.sigmoid(feats @ self.weight + self.bias) * ok.to(feats.dtype)

    def forward(self, target: torch.Tensor, refined: torch.Tensor, feats: torch.Tensor,
                ok: torch.Tensor) -> torch.Tensor:
        """Targets (E,2) moved ``alpha`` of the way to their refinement; differentiable in the
        refiner's parameters and in ``target``."""
        a = self.alpha(feats, ok).to(target.dtype)[:, None]  # feats (E,4) float, ok (E,) bool
        return target + a * (refined.to(target.dtype) - target)

    # ------------------------------------------------------------------ persistence
    def meta(self) -> dict:
        return {"format": META_FORMAT, "features": list(FEATURES), "window": self.window,
                "levels": self.levels, "max_move_px": self.max_move_px,
                "normalise": self.normalise}

    def save(self, path: str | Path) -> None:
        """Weights to ``path`` (safetensors) and meta to ``path`` + ``.json``, atomically."""
        save_module(path, self, self.meta())

    @staticmethod
    def load(path: str | Path) -> PhotometricRefiner:
        """A refiner from :meth:`save`'s two files; ``WeightsError`` names the file and the
        problem."""
        meta = read_meta(path, META_FORMAT)
        try:
            ref = PhotometricRefiner(window=int(meta["window"]), levels=int(meta["levels"]),
                                     max_move_px=float(meta["max_move_px"]),
                                     normalise=bool(meta.get("normalise", True)))
        except (KeyError, TypeError, ValueError) as exc:
            raise WeightsError(meta_path(Path(path)), f"bad metadata ({exc})") from None
        load_weights(path, ref)
        return ref
