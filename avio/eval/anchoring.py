"""How much of its start's error a front end's match keeps, along the epipolar line.

In tracking every match starts at the reprojection through the current estimate and the
front end moves it toward the image evidence. On a sequence with depth the true target of each
match is known, so the component along the epipolar line (the one that carries depth, hence
scale) of the start's error and of the match's error can be compared. Their least-squares slope
through zero is the share of a start's error the match keeps: 0 when the match ignores where it
started, 1 when it echoes it. A front end that keeps part of its start's error confirms the
estimate it started from; reading an edge's correlation once and reusing it while the start
barely moves freezes that share (docs/speed.md, fourteenth round).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from avio.data.types import GroundTruth
from avio.errors import ArgumentError
from avio.eval.epipolar import camera_poses, depth_targets, inside_groundtruth


def along_epipolar(start_uv: np.ndarray, match_uv: np.ndarray, true_uv: np.ndarray,
                   at_infinity_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed errors (N,) of the starts and of the matches along the epipolar direction (from
    the source pixel's image at infinite depth toward its true target), and the parallax (N,),
    the distance between the two, in pixels."""
    par = np.asarray(true_uv, np.float64) - np.asarray(at_infinity_uv, np.float64)
    norm = np.linalg.norm(par, axis=1)
    u = par / np.maximum(norm, 1e-12)[:, None]
    start = np.sum((np.asarray(start_uv, np.float64) - true_uv) * u, axis=1)
    match = np.sum((np.asarray(match_uv, np.float64) - true_uv) * u, axis=1)
    return start, match, norm


def anchoring_stats(start_err: np.ndarray, match_err: np.ndarray) -> dict:
    """The share of the start's error the matches keep (slope through zero), the correlation of
    the two errors, and their means (pixels)."""
    n = int(np.size(start_err))
    if n < 2 or not np.any(start_err):
        return {"matches_used": n}
    slope = float(np.dot(start_err, match_err) / np.dot(start_err, start_err))
    return {"matches_used": n, "kept_share": slope,
            "correlation": float(np.corrcoef(start_err, match_err)[0, 1]),
            "start_along_mean_px": float(np.mean(start_err)),
            "match_along_mean_px": float(np.mean(match_err))}


def start_anchoring(log: dict[str, np.ndarray], frame_t_ns: np.ndarray, gt: GroundTruth,
                    K: np.ndarray, T_bc: np.ndarray, depth_of: Callable[[int], np.ndarray],
                    source: str | Path, min_parallax_px: float = 1.0,
                    max_error_px: float = 8.0) -> dict:
    """:func:`anchoring_stats` of the matches in ``log`` (:meth:`EdgeLog.arrays`, with starts),
    overall and for the fresh matches (into the frame being tracked, whose starts come from the
    IMU prediction) and the refined ones. ``depth_of(i)`` is frame ``i``'s depth map (metres).

    Matches are left out whose source pixel has no visible true target, whose parallax is
    below ``min_parallax_px`` (no epipolar direction), or whose start or match lies more than
    ``max_error_px`` from the truth (mismatches, which the solver's robust weights discount)."""
    if "start_uv" not in log:
        raise ArgumentError("the edge log has no starts (start_uv)")
    src, dst = log["src_id"].astype(np.int64), log["dst_id"].astype(np.int64)
    ids = np.unique(np.concatenate([src, dst]))
    ids = ids[inside_groundtruth(gt, frame_t_ns[ids])]
    true_uv = np.full((src.size, 2), np.nan)
    at_inf = np.full((src.size, 2), np.nan)
    if ids.size:
        R_wc, p_wc = camera_poses(gt, frame_t_ns[ids], T_bc, source)
        pos = {int(f): k for k, f in enumerate(ids)}
        depth = {int(f): depth_of(int(f)) for f in ids}
        Kinv = np.linalg.inv(K)
        pairs = np.stack([src, dst], 1)
        for s, d in np.unique(pairs, axis=0):
            if int(s) not in pos or int(d) not in pos:
                continue
            m = np.flatnonzero((src == s) & (dst == d))
            a, b = pos[int(s)], pos[int(d)]
            uv = log["src_uv"][m].astype(np.float64)
            t, ok = depth_targets(depth[int(s)], depth[int(d)], uv, R_wc[a], p_wc[a], R_wc[b],
                                  p_wc[b], K)
            h = np.c_[uv, np.ones(len(uv))] @ (K @ R_wc[b].T @ R_wc[a] @ Kinv).T
            true_uv[m] = np.where(ok[:, None], t, np.nan)
            at_inf[m] = h[:, :2] / h[:, 2:3]
    keep = np.isfinite(true_uv).all(1)
    start_e, match_e, par = (np.zeros(0),) * 3
    if keep.any():
        start_e, match_e, par = along_epipolar(log["start_uv"][keep], log["dst_uv"][keep],
                                               true_uv[keep], at_inf[keep])
    good = (par >= min_parallax_px)
    for uv in ("start_uv", "dst_uv"):
        good &= np.linalg.norm(log[uv][keep].astype(np.float64) - true_uv[keep], axis=1) \
            <= max_error_px
    fresh = (dst == log["at_id"].astype(np.int64))[keep]
    out = {"min_parallax_px": min_parallax_px, "max_error_px": max_error_px}
    return out | anchoring_stats(start_e[good], match_e[good]) | {
        "fresh": anchoring_stats(start_e[good & fresh], match_e[good & fresh]),
        "refined": anchoring_stats(start_e[good & ~fresh], match_e[good & ~fresh])}
