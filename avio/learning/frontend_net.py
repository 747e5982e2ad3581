"""The visual front-end network, (A) + (B) + (C), and its two size presets.

``paper``: DPVO's sizes (encoder base width 32, 128 matching + 384 context channels, update
width 384, 96 patches per frame, ~9,600 edges, 752x480 input) — a GPU preset.
``cpu``: sized for ~10 frames/s on 2 CPU cores: 376x240 input (half EuRoC), base width 16,
64 matching + 128 context channels, update width 128, 48 patches per frame, ~5,000 edges.
All coordinates inside the network are feature pixels (network-input pixels / 4).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from avio.errors import ConfigError
from avio.learning.correspondence import CorrespondencePredictor, correlation, feature_pyramid
from avio.learning.encoder import FeatureEncoder, normalize_image
from avio.learning.patchify import sample_patches


@dataclass(frozen=True)
class FrontendConfig:
    """Sizes of the front-end network; ``input_*`` is the image size the network sees."""

    name: str
    input_width: int
    input_height: int
    encoder_width: int
    match_dim: int
    context_dim: int
    update_dim: int
    patches_per_frame: int
    max_edges: int
    corr_radius: int = 3
    corr_levels: int = 2
    patch_radius: int = 1

    @property
    def corr_dim(self) -> int:
        """Length of one edge's correlation feature vector."""
        k = (2 * self.patch_radius + 1) ** 2
        return self.corr_levels * k * (2 * self.corr_radius + 1) ** 2

    def to_dict(self) -> dict:
        """Plain dict (stored in the weights' metadata)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> FrontendConfig:
        """Inverse of :meth:`to_dict`; ConfigError on unknown keys."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"unknown front-end config keys: {sorted(unknown)}")
        return cls(**d)


PRESETS: dict[str, FrontendConfig] = {
    "cpu": FrontendConfig("cpu", 376, 240, 16, 64, 128, 128, 48, 5000),
    "paper": FrontendConfig("paper", 752, 480, 32, 128, 384, 384, 96, 9600),
}


def preset(name: str) -> FrontendConfig:
    """The named size preset (``cpu`` or ``paper``)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown front-end preset {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]


@dataclass
class FrameFeatures:
    """Encoded frames: matching pyramid (levels of (F,C,h,w)) and context map (F,Cc,h,w)."""

    pyramid: list[torch.Tensor]
    context: torch.Tensor
    grad: torch.Tensor | None = None


class FrontendNet(nn.Module):
    """Encoders plus correspondence predictor; stateless between calls."""

    def __init__(self, config: FrontendConfig) -> None:
        super().__init__()
        self.config = config
        self.fnet = FeatureEncoder(config.match_dim, config.encoder_width, "instance")
        self.inet = FeatureEncoder(config.context_dim, config.encoder_width, "none")
        self.update = CorrespondencePredictor(config.corr_dim, config.context_dim,
                                              config.update_dim)

    def encode(self, images_u8: torch.Tensor) -> FrameFeatures:
        """Grey uint8 images (F,H,W) at the network input size -> their features."""
        x = normalize_image(images_u8)
        return FrameFeatures(feature_pyramid(self.fnet(x), self.config.corr_levels),
                             self.inet(x))

    def patch_features(self, feats: FrameFeatures, patch_frame: torch.Tensor,
                       centers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Matching patches (P,C,K) and context vectors (P,Cc) at feature-pixel ``centers``."""
        gmap = sample_patches(feats.pyramid[0], patch_frame, centers, self.config.patch_radius)
        ctx = sample_patches(feats.context, patch_frame, centers, 0)[..., 0]
        return gmap, ctx

    def predict(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
                patch_frame: torch.Tensor, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                coords: torch.Tensor, frame_rank: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Edges (patch, target frame) at current reprojections ``coords`` (E,2) feature px ->
        flow delta (E,2) feature px and confidence (E,2).

        Frame indices address ``feats``; ``frame_rank`` (F,) maps them to time order (the
        predictor links edges to the previous and next frame), identity when None.
        """
        x = self.embed_edges(feats, gmap, ctx, edge_patch, edge_dst, coords)
        return self.refine_edges(x, patch_frame, edge_patch, edge_dst, frame_rank)

    def embed_edges(self, feats: FrameFeatures, gmap: torch.Tensor, ctx: torch.Tensor,
                    edge_patch: torch.Tensor, edge_dst: torch.Tensor, coords: torch.Tensor
                    ) -> torch.Tensor:
        """Per-edge features (E,dim) from the correlation at ``coords``: the costly part, which
        depends on nothing but the edge's own patch, target frame and start."""
        return self.update.embed(self.edge_correlation(feats, gmap, edge_patch, edge_dst, coords),
                                 ctx[edge_patch])

    def edge_correlation(self, feats: FrameFeatures, gmap: torch.Tensor,
                         edge_patch: torch.Tensor, edge_dst: torch.Tensor, coords: torch.Tensor
                         ) -> torch.Tensor:
        """The correlation rows (E, corr_dim) of the edges at their starts ``coords``."""
        return correlation(gmap, feats.pyramid, edge_patch, edge_dst, coords,
                           self.config.corr_radius, self.config.patch_radius)

    def refine_edges(self, x: torch.Tensor, patch_frame: torch.Tensor, edge_patch: torch.Tensor,
                     edge_dst: torch.Tensor, frame_rank: torch.Tensor | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """Flow delta and confidence of edges with features ``x`` (see :meth:`predict`)."""
        return self.update.refine(x, edge_patch,
                                  *self.edge_frames(patch_frame, edge_patch, edge_dst, frame_rank))

    @staticmethod
    def edge_frames(patch_frame: torch.Tensor, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                    frame_rank: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Each edge's source and target frame as the predictor sees them (time ranks)."""
        src, dst = patch_frame[edge_patch], edge_dst
        if frame_rank is not None:
            src, dst = frame_rank[src], frame_rank[dst]
        return src, dst
