"""The map of a run: the 3-D points of the keyframe patches whose depths converged.

The tracker calls :meth:`MapCollector.keyframe_leaves` while its oldest keyframe leaves the
window (``VisualOdometry.retire_listeners``), so each point is the patch's state at that moment:
its inverse depth solved over the keyframe's whole stay in the window, with that keyframe's
final pose. :meth:`MapCollector.finish` adds the keyframes still in the window at the end.

A patch's point is kept (*converged*) when
- the tracker was metric (VIO: initialised and solving VIBA; VO: initialised, scale-free),
- the last solved round matched it into at least ``min_observations`` other window frames with
  confidence at least ``min_confidence`` (the mean of the two axes),
- its inverse depth lies strictly inside the solver's clamp (``VoConfig.min_inv_depth`` to
  ``max_inv_depth``: a clamped depth was not solved) and it is at least ``MIN_DEPTH`` in front
  of its camera,
- at the end of the run only: its keyframe has at least ``min_newer_keyframes`` newer frames
  in the window (a leaving keyframe has a whole window of them).
Memory grows with the map alone (a few arrays per keyframe; a 30 s run has a few thousand
points). The grey values are sampled from each frame's image while the tracker holds it
(:meth:`on_frame`), so writing the map reads no image again; a keyframe that was never seen
there (a collector attached late) has its image read on demand (:meth:`points`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from avio.errors import ConfigError
from avio.geometry.projection import MIN_DEPTH, backproject, camera_poses
from avio.vio.visual_odometry import VisualOdometry

# the undistorted grey image (H,W) uint8 of the frame at t_ns (a keyframe's)
ImageAt = Callable[[int], np.ndarray]


@dataclass(frozen=True)
class MapConfig:
    """When a patch's point counts as converged (see the module doc)."""

    min_observations: int = 3
    min_confidence: float = 0.5
    min_newer_keyframes: int = 3

    def __post_init__(self) -> None:
        if self.min_observations < 1 or self.min_newer_keyframes < 0:
            raise ConfigError("min_observations must be >= 1 and min_newer_keyframes >= 0")
        if not 0 <= self.min_confidence < 1:
            raise ConfigError(f"min_confidence must lie in [0, 1), got {self.min_confidence}")


@dataclass
class MapPoints:
    """Points in the world frame (metric for VIO) with their keyframe, pixel and grey value."""

    xyz: np.ndarray  # (N,3) world
    depth: np.ndarray  # (N,) along the keyframe camera's z axis
    uv: np.ndarray  # (N,2) patch centre in the keyframe image
    frame: np.ndarray  # (N,) keyframe id
    t_ns: np.ndarray  # (N,) keyframe time
    observations: np.ndarray  # (N,) confident matches in the last solved round
    grey: np.ndarray | None = None  # (N,) uint8, the keyframe image at the patch centre

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @classmethod
    def concat(cls, parts: list[MapPoints]) -> MapPoints:
        """One set of points from several (grey only if every part has it)."""
        if not parts:
            return cls(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 2)), np.zeros(0, np.int64),
                       np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8))
        grey = (np.concatenate([p.grey for p in parts])
                if all(p.grey is not None for p in parts) else None)
        cat = {name: np.concatenate([getattr(p, name) for p in parts])
               for name in ("xyz", "depth", "uv", "frame", "t_ns", "observations")}
        return cls(**cat, grey=grey)


class MapCollector:
    """Collects :class:`MapPoints` from a tracker as its keyframes leave the window."""

    def __init__(self, config: MapConfig | None = None) -> None:
        self.cfg = config or MapConfig()
        self.keyframes = 0  # keyframes that gave points
        self._parts: list[MapPoints] = []
        self._n = 0
        self._tracker: VisualOdometry | None = None
        # frame id -> grey values of its patches (in the graph's patch order), sampled from
        # the image the tracker read for it, for the frames still in the window
        self._grey: dict[int, np.ndarray] = {}

    @property
    def n_points(self) -> int:
        return self._n

    def attach(self, tracker: VisualOdometry) -> None:
        """Listen to ``tracker``'s leaving keyframes."""
        if self._tracker is not tracker:
            self._tracker = tracker
            tracker.retire_listeners.append(self.keyframe_leaves)

    def on_frame(self, i: int, tracker: VisualOdometry) -> None:
        """A frame listener (``run_visual_inertial(..., on_frame=...)``) that attaches on the
        first frame (no keyframe leaves before, the window then holds one frame) and samples
        the grey values of the newest frame's patches from the image just read."""
        self.attach(tracker)
        g, last = tracker.graph, tracker.last_image
        if last is None or not len(g):
            return
        fid, image = last
        if fid != g.frame_ids[-1] or fid in self._grey:
            return  # a frame not tracked (skipped or dropped), or one already sampled
        window = set(g.frame_ids)
        self._grey = {f: v for f, v in self._grey.items() if f in window}
        self._grey[fid] = _sample(np.asarray(image), g.patch_uv[g.patches_of([fid])].numpy())

    def keyframe_leaves(self, tracker: VisualOdometry) -> None:
        """The oldest keyframe (graph index 0) is leaving: keep its converged points."""
        self._collect(tracker, 0)

    def finish(self) -> None:
        """Keep the converged points of the keyframes still in the window (end of the run),
        then stop listening."""
        tr = self._tracker
        if tr is None:
            return
        newest = len(tr.graph) - 1
        for k in range(newest + 1):
            if newest - k >= self.cfg.min_newer_keyframes:
                self._collect(tr, k)
        tr.retire_listeners.remove(self.keyframe_leaves)
        self._tracker = None

    def points(self, image_at: ImageAt | None = None) -> MapPoints:
        """Every point so far; with ``image_at`` their grey values too (one image read per
        keyframe, remembered)."""
        if image_at is not None:
            for k, part in enumerate(self._parts):
                if part.grey is None and len(part):
                    grey = _sample(np.asarray(image_at(int(part.t_ns[0]))), part.uv)
                    self._parts[k] = replace(part, grey=grey)
        return MapPoints.concat(self._parts)

    def _collect(self, tracker: VisualOdometry, k: int) -> None:
        if not getattr(tracker, "vio_ready", tracker.initialized):
            return  # before the (VIO) initialisation the map has no metric scale yet
        g, cfg = tracker.graph, tracker.cfg
        fid = g.frame_ids[k]
        idx = g.patches_of([fid])
        if idx.numel() == 0:
            return
        obs = self._observations(tracker, fid, idx.numel())
        d = g.inv_depth[idx]
        keep = ((obs >= self.cfg.min_observations) & (d > cfg.min_inv_depth)
                & (d < cfg.max_inv_depth) & (1.0 / d > MIN_DEPTH))
        if not bool(keep.any()):
            return
        idx, d, obs = idx[keep], d[keep], obs[keep]
        uv = g.patch_uv[idx]
        R_wc, t_wc = camera_poses(g.R[k], g.t[k], tracker.T_bc)
        X_c = backproject(uv, d, tracker.K)
        X_w = X_c @ R_wc.T + t_wc
        n = int(idx.numel())
        grey = self._grey.pop(fid, None)
        if grey is not None:
            grey = grey[keep.numpy()] if grey.shape[0] == keep.shape[0] else None
        self._parts.append(MapPoints(
            X_w.numpy().copy(), (1.0 / d).numpy(), uv.numpy().copy(),
            np.full(n, fid, np.int64), np.full(n, g.t_ns[k], np.int64),
            obs.numpy().astype(np.int64), grey))
        self._n += n
        self.keyframes += 1

    def _observations(self, tracker: VisualOdometry, fid: int, n: int) -> torch.Tensor:
        """Confident matches (n,) of keyframe ``fid``'s patches in the last round (zeros when
        that round did not see them). A frame's patches are contiguous in the graph and in
        the round's patch set, in the same order."""
        pred = tracker.last_prediction
        if pred is None:
            return torch.zeros(n, dtype=torch.long)
        own = (pred.patches.frame == fid).nonzero(as_tuple=True)[0]
        if own.numel() != n:
            return torch.zeros(n, dtype=torch.long)
        conf = pred.confidence.detach().mean(-1)
        sel = (pred.edge_src == fid) & (conf >= self.cfg.min_confidence)
        return torch.bincount(pred.edge_patch[sel] - own[0], minlength=n)[:n]


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Grey values (N,) uint8 of ``image`` at the pixels nearest to ``uv`` (N,2), clipped to
    the image."""
    h, w = image.shape[:2]
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    return image[v, u].astype(np.uint8)
