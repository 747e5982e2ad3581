"""The safety gate of online learning: keep an adapted state only when a criterion that needs no
ground truth, measured on frames it did not learn from, improves; otherwise roll back.

The criterion (:func:`far_view_error`) asks the run's geometry to predict views it never
matched: the map points of the held-out keyframes, projected through the trajectory into frames
1 and 2 s later (beyond the sliding window), are searched for there by Lucas-Kanade on
contrast-normalised images. A better trajectory and better depths put the projections nearer to
where the points are found. It is scale-free: the metric scale is not judged
(docs/online_learning.md, "A safety gate").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from avio.errors import ConfigError
from avio.learning.lucas_kanade import track_points


@dataclass(frozen=True)
class GateConfig:
    """Which frames the gate holds out of learning, and how much better a candidate must be."""

    enabled: bool = True
    period: int = 100  # frames: one held-out block in every period
    block: int = 25  # frames of each held-out block (from the period's middle)
    margin: float = 0.005  # a candidate must beat the kept state's criterion by this fraction

    def __post_init__(self) -> None:
        if self.period < 2 or not 1 <= self.block < self.period:
            raise ConfigError(f"gate period must be >= 2 and 1 <= block < period, got "
                              f"period {self.period}, block {self.block}")
        if not 0 <= self.margin < 1:
            raise ConfigError(f"gate margin must lie in [0, 1), got {self.margin}")


def held_out(n: int, cfg: GateConfig) -> np.ndarray:
    """(n,) bool: the frames learning skips and the gate measures: ``block`` frames in the
    middle of every ``period`` (not at a period's start, where the first one initialises, nor at
    its end, so that the far views of the last block exist). A sequence shorter than a period
    holds out the same share of its frames (at least one), from its middle."""
    period, block = cfg.period, cfg.block
    if n < period:
        period, block = max(n, 1), max(1, min(n - 1, round(n * cfg.block / cfg.period)))
    start = (period - block) // 2
    phase = np.arange(n) % period
    return (phase >= start) & (phase < start + block)


def learning_switches(mask: np.ndarray, modules: tuple[str, ...]) -> dict[int, tuple[str, ...]]:
    """``run_visual_inertial``'s switches: learning ``modules`` outside ``mask``, off inside."""
    out: dict[int, tuple[str, ...]] = {}
    prev = None
    for i, skip in enumerate(np.asarray(mask, dtype=bool)):
        if prev is None or skip != prev:
            out[i] = () if skip else tuple(modules)
        prev = skip
    return out


def gated_switches(n: int, modules: tuple[str, ...], start: int = 0, stop: int | None = None,
                   cfg: GateConfig | None = None) -> dict[int, tuple[str, ...]]:
    """The switches of one pass of ``n`` frames that learns ``modules`` from ``start`` until
    ``stop`` (default: the end) except in the gate's held-out frames."""
    active = np.zeros(n, dtype=bool)
    active[start:stop] = True
    return learning_switches(held_out(n, cfg or GateConfig()) | ~active, modules)


@dataclass
class GateDecision:
    """One comparison of a candidate with the kept state (lower criterion is better)."""

    candidate: float
    kept: float
    keep: bool

    @staticmethod
    def of(candidate: float, kept: float, margin: float) -> GateDecision:
        """Keep the candidate when its criterion is finite and below ``(1 - margin)`` times the
        kept state's (a kept state without a finite criterion yields to any finite one)."""
        ok = bool(np.isfinite(candidate)) and (not np.isfinite(kept)
                                               or candidate < (1.0 - margin) * kept)
        return GateDecision(float(candidate), float(kept), ok)


class MapPointsLike(Protocol):
    """The map points the criterion needs (``avio.vio.keyframe_map.MapPoints`` has them)."""

    xyz: np.ndarray  # (N,3) world
    uv: np.ndarray  # (N,2) patch centre in its keyframe image
    frame: np.ndarray  # (N,) keyframe index


def local_contrast(image: np.ndarray, sigma: float = 8.0) -> np.ndarray:
    """``image`` (H,W) uint8 with its local mean removed and its local contrast normalised
    (Gaussian windows of ``sigma`` px), as uint8 around 128: the far views of
    :func:`far_view_error` are found despite exposure and lighting changes, which
    Lucas-Kanade's brightness constancy does not allow."""
    f = image.astype(np.float32)
    mean = cv2.GaussianBlur(f, (0, 0), sigma)
    var = cv2.GaussianBlur(f * f, (0, 0), sigma) - mean * mean
    out = (f - mean) / np.sqrt(np.maximum(var, 25.0)) * 40.0 + 128.0
    return np.clip(out, 0, 255).astype(np.uint8)


def far_view_error(points: MapPointsLike, t_ns: np.ndarray, p_wb: np.ndarray, R_wb: np.ndarray,
                   T_bc: np.ndarray, K: np.ndarray, image_of: Callable[[int], np.ndarray],
                   frames: np.ndarray | None = None, gaps_s: tuple[float, ...] = (1.0, 2.0),
                   window: int = 21, max_px: float = 12.0) -> dict:
    """How well the run's geometry predicts views it never matched: every map point (its
    keyframe in ``frames``, a bool mask over frame indices) is projected through the run's
    trajectory into the frames ``gaps_s`` later (beyond the window), and found there by
    Lucas-Kanade from its keyframe patch started at the projection. The error of a point is
    the distance of the projection to where it was found (``max_px`` when it was not found or
    lies farther). Scale-free: it sees drift and shape, not the metric scale."""
    h, w = image_of(0).shape[:2]
    errs: list[np.ndarray] = []
    R_bc, t_bc = T_bc[:3, :3], T_bc[:3, 3]
    by_key: dict[int, np.ndarray] = {}
    for k, f in enumerate(points.frame):
        by_key.setdefault(int(f), []).append(k)
    for f, idx in by_key.items():
        if frames is not None and not (f < len(frames) and frames[f]):
            continue
        idx = np.asarray(idx)
        src = image_of(f)
        for gap in gaps_s:
            j = int(np.searchsorted(t_ns, t_ns[f] + int(gap * 1e9)))
            if j >= len(t_ns):
                continue
            R_wc, t_wc = R_wb[j] @ R_bc, R_wb[j] @ t_bc + p_wb[j]
            X_c = (points.xyz[idx] - t_wc) @ R_wc
            z = X_c[:, 2]
            uv = (X_c[:, :2] / np.maximum(z, 1e-9)[:, None]) * K[[0, 1], [0, 1]] + K[:2, 2]
            inside = (z > 0.1) & (uv[:, 0] > 10) & (uv[:, 0] < w - 10) & (uv[:, 1] > 10) \
                & (uv[:, 1] < h - 10)
            if not inside.any():
                continue
            r = track_points(src, image_of(j), points.uv[idx[inside]], uv[inside], window,
                             levels=2, backward=True)
            d = np.linalg.norm(r.uv - uv[inside], axis=-1)
            good = r.ok & (r.fb_px < 0.5)
            errs.append(np.where(good, np.minimum(d, max_px), max_px))
    if not errs:
        return {"mean_px": float("nan"), "median_px": float("nan"), "points": 0}
    e = np.concatenate(errs)
    return {"mean_px": float(e.mean()), "median_px": float(np.median(e)), "points": int(e.size)}
