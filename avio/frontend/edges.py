"""The edge interface between a visual front end and the back end.

A *patch* is a pixel (full-resolution, undistorted image) in its source frame with an initial
inverse depth; an *edge* links a patch to a target frame. A front end receives edges with their
initial reprojections and returns, per edge, a target pixel and a 2-D confidence in (0, 1); the
back end minimises the confidence-weighted distance between targets and reprojections.
Frame ids are whatever the caller passed to ``add_frame``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from avio.errors import ArgumentError


@dataclass
class PatchSet:
    """Patches: source frame id (P,), centre pixel (P,2) full resolution, inverse depth (P,)."""

    frame: torch.Tensor
    uv: torch.Tensor
    inv_depth: torch.Tensor

    def __post_init__(self) -> None:
        p = self.frame.shape[0]
        if self.frame.shape != (p,) or self.uv.shape != (p, 2) or self.inv_depth.shape != (p,):
            raise ArgumentError(f"inconsistent patch shapes: frame {tuple(self.frame.shape)}, "
                             f"uv {tuple(self.uv.shape)}, inv_depth {tuple(self.inv_depth.shape)}")

    def __len__(self) -> int:
        return int(self.frame.shape[0])


@dataclass
class EdgeSet:
    """Edges (patch index, target frame id) with initial and predicted targets and confidence."""

    patches: PatchSet
    edge_patch: torch.Tensor  # (E,) long, index into patches
    edge_dst: torch.Tensor  # (E,) long, target frame id
    init_uv: torch.Tensor  # (E,2) reprojection the prediction started from
    target_uv: torch.Tensor  # (E,2) predicted match, full-resolution pixels
    confidence: torch.Tensor  # (E,2) in (0,1), per image axis

    def __post_init__(self) -> None:
        e = self.edge_patch.shape[0]
        shapes = {"edge_dst": (self.edge_dst, (e,)), "init_uv": (self.init_uv, (e, 2)),
                  "target_uv": (self.target_uv, (e, 2)), "confidence": (self.confidence, (e, 2))}
        for name, (t, shape) in shapes.items():
            if tuple(t.shape) != shape:
                raise ArgumentError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
        n_p = len(self.patches)
        if e and (int(self.edge_patch.min()) < 0 or int(self.edge_patch.max()) >= n_p):
            raise ArgumentError("edge_patch indexes outside the patch set")
        if e and not bool(((self.confidence > 0) & (self.confidence < 1)).all()):
            raise ArgumentError("confidence must lie in (0, 1)")

    def __len__(self) -> int:
        return int(self.edge_patch.shape[0])

    @property
    def patch_frame(self) -> torch.Tensor:
        return self.patches.frame

    @property
    def patch_uv(self) -> torch.Tensor:
        return self.patches.uv

    @property
    def inv_depth(self) -> torch.Tensor:
        return self.patches.inv_depth

    @property
    def edge_src(self) -> torch.Tensor:
        """Source frame id of every edge."""
        return self.patches.frame[self.edge_patch]


class Frontend(Protocol):
    """What the VIO loop needs from a front end (learned or KLT)."""

    name: str
    # solver weight = confidence ** this unless VoConfig.confidence_power overrides it
    confidence_power: float

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        """Take a new undistorted grey frame (H,W) uint8 at full resolution."""

    def remove_frame(self, frame_id: int) -> None:
        """Forget a frame that left the window."""

    def select_patches(self, frame_id: int, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
        """Choose ``n`` patch centres (n,2), full-resolution pixels, in a stored frame."""

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        """Targets and confidences for edges starting at reprojections ``init_uv`` (E,2)."""


class TargetWrapper:
    """A front end that keeps ``inner``'s patches and confidences and replaces its targets
    (:meth:`_targets`); delegates the rest of the protocol (and any other attribute)."""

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
