"""Pyramidal Lucas-Kanade on the full-resolution images, per (source, target) frame pair: the
photometric refinement that the ceilings, the learned refiner and the safety gate share."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


@dataclass
class LkResult:
    """Per point: where LK found it (N,2), whether it converged (N,), its mean absolute
    intensity difference over the window (N,), and with ``backward`` the forward-backward
    distance in px (N,) (else None)."""

    uv: np.ndarray
    ok: np.ndarray
    error: np.ndarray
    fb_px: np.ndarray | None


def track_points(src_image: np.ndarray, dst_image: np.ndarray, uv0: np.ndarray,
                 start: np.ndarray, window: int = 21, levels: int = 1,
                 backward: bool = False) -> LkResult:
    """LK of the points ``uv0`` (N,2) of ``src_image`` into ``dst_image``, started at
    ``start`` (N,2); with ``backward`` it also tracks the result back, started at ``uv0``."""
    p0 = np.ascontiguousarray(uv0, dtype=np.float32).reshape(-1, 1, 2)
    p1 = np.ascontiguousarray(start, dtype=np.float32).reshape(-1, 1, 2).copy()
    kw = {"winSize": (window, window), "maxLevel": levels, "criteria": LK_CRITERIA,
          "flags": cv2.OPTFLOW_USE_INITIAL_FLOW}
    p1, ok, err = cv2.calcOpticalFlowPyrLK(src_image, dst_image, p0, p1, **kw)
    uv = p1.reshape(-1, 2).astype(np.float64)
    good = (ok.reshape(-1) == 1) & np.isfinite(uv).all(-1)
    fb = None
    if backward:
        back, ok2, _ = cv2.calcOpticalFlowPyrLK(dst_image, src_image, p1.copy(), p0.copy(), **kw)
        fb = np.linalg.norm(back.reshape(-1, 2).astype(np.float64) - p0.reshape(-1, 2), axis=-1)
        good &= (ok2.reshape(-1) == 1) & np.isfinite(fb)
        fb = np.where(np.isfinite(fb), fb, np.inf)
    with np.errstate(invalid="ignore"):  # a lost point's residual may be NaN
        error = np.asarray(err, dtype=np.float64).reshape(-1)
    return LkResult(uv, good, np.where(np.isfinite(error), error, np.inf), fb)


def track_edges(image_of: Mapping[int, np.ndarray] | Callable[[int], np.ndarray],
                src: np.ndarray, dst: np.ndarray, uv0: np.ndarray, start: np.ndarray,
                window: int = 21, levels: int = 1, backward: bool = False) -> LkResult:
    """:func:`track_points` of edges (source frame ``src``, target frame ``dst``, (E,) ids),
    one call per frame pair; ``image_of`` maps a frame id to its grey image."""
    get = image_of.__getitem__ if isinstance(image_of, Mapping) else image_of
    n = len(src)
    out = LkResult(np.asarray(start, dtype=np.float64).copy(), np.zeros(n, bool),
                   np.full(n, np.inf), np.full(n, np.inf) if backward else None)
    for s, d in {(int(a), int(b)) for a, b in zip(src, dst, strict=True)}:
        m = np.nonzero((src == s) & (dst == d))[0]
        r = track_points(get(s), get(d), uv0[m], start[m], window, levels, backward)
        out.uv[m], out.ok[m], out.error[m] = r.uv, r.ok, r.error
        if backward:
            out.fb_px[m] = r.fb_px
    return out
