"""Accuracy of a front end's matches on real images: epipolar distance under ground-truth poses.

Real sequences have no ground-truth depth, so a match cannot be checked point to point, but its
target must lie on the epipolar line of its source pixel under the true relative camera pose.
The distance to that line (pixels of the undistorted frames) is a lower bound on the match
error (the component along the line is invisible); it only means something with baseline, so
frame pairs whose camera centres are closer than ``min_baseline_m`` are left out. Errors of the
calibration, the ground truth and the camera-IMU time offset add a floor shared by every front
end, so the numbers compare front ends on the same sequence rather than measure either alone.
On synthetic sequences, which carry depth, the two-frame check also measures the full 2-D error
(:func:`depth_targets`): a front end can gain across the line and lose along it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.stats import spearmanr

from avio.data.pose_interp import interpolate_poses
from avio.data.types import GroundTruth
from avio.errors import ArgumentError
from avio.frontend.edges import PatchSet
from avio.geometry.so3_np import hat

if TYPE_CHECKING:
    from avio.data.sequence import Sequence
    from avio.frontend.edges import Frontend


def epipolar_distances(src_uv: np.ndarray, dst_uv: np.ndarray, R_wc_src: np.ndarray,
                       p_wc_src: np.ndarray, R_wc_dst: np.ndarray, p_wc_dst: np.ndarray,
                       K: np.ndarray) -> np.ndarray:
    """Pixel distance (N,) of each ``dst_uv`` to the epipolar line of its ``src_uv``.

    Camera poses T_wc (rotations (N,3,3), centres (N,3)) of the two frames, pinhole ``K``."""
    R = np.einsum("nji,njk->nik", R_wc_dst, R_wc_src)  # R_dst_src
    t = np.einsum("nji,nj->ni", R_wc_dst, p_wc_src - p_wc_dst)  # source centre in dst frame
    Kinv = np.linalg.inv(K)
    F = Kinv.T[None] @ hat(t) @ R @ Kinv[None]
    xs = np.concatenate([src_uv, np.ones((len(src_uv), 1))], 1)
    xd = np.concatenate([dst_uv, np.ones((len(dst_uv), 1))], 1)
    line = np.einsum("nij,nj->ni", F, xs)
    return np.abs((xd * line).sum(-1)) / np.maximum(np.linalg.norm(line[:, :2], axis=1), 1e-300)


def depth_targets(depth_src: np.ndarray, depth_dst: np.ndarray, src_uv: np.ndarray,
                  R_wc_src: np.ndarray, p_wc_src: np.ndarray, R_wc_dst: np.ndarray,
                  p_wc_dst: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True targets (N,2) of source pixels ``src_uv`` (N,2) from the source frame's depth map
    (metres, 0 = invalid; nearest pixel) under camera poses T_wc (rotation (3,3), centre (3,))
    of the two frames; and which are visible (N,) bool: valid depth, and the pre-training's
    ground-truth rule (:func:`avio.learning.edge_problem.true_matches`: in front, inside, not
    occluded)."""
    from avio.learning.edge_problem import sample_depth, true_matches

    depth = torch.from_numpy(np.stack([depth_src, depth_dst]).astype(np.float64))
    uv = torch.from_numpy(np.asarray(src_uv, dtype=np.float64))
    n = len(uv)
    src, dst = torch.zeros(n, dtype=torch.long), torch.ones(n, dtype=torch.long)
    z = sample_depth(depth, src, uv)
    R = torch.from_numpy(np.stack([R_wc_src, R_wc_dst]).astype(np.float64))
    t = torch.from_numpy(np.stack([p_wc_src, p_wc_dst]).astype(np.float64))
    intrinsics = torch.tensor([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dtype=torch.float64)
    target, valid = true_matches(depth, R, t, torch.eye(4, dtype=torch.float64), intrinsics,
                                 uv, 1.0 / z.clamp_min(1e-9), src, dst)
    return target.numpy(), (valid & (z > 0)).numpy()


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """The value below which half the total weight ``w`` lies (lower weighted median)."""
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cum, 0.5 * cum[-1])])


def _stats(err: np.ndarray, conf: np.ndarray) -> dict:
    """Median, mean, share within 1 and 3 px, confidence-error Spearman rho, and the median
    weighted by confidence (the solver's weights: what it effectively fits)."""
    if err.size == 0:
        return {"matches_used": 0}
    rho = spearmanr(conf, err).statistic if err.size > 2 and np.ptp(conf) > 0 else float("nan")
    wmed = weighted_median(err, conf) if conf.sum() > 0 else float("nan")
    return {"matches_used": int(err.size), "median_px": float(np.median(err)),
            "confidence_weighted_median_px": wmed,
            "mean_px": float(err.mean()), "within_1px": float((err < 1).mean()),
            "within_3px": float((err < 3).mean()), "confidence_error_spearman": float(rho)}


def inside_groundtruth(gt: GroundTruth, t_ns: np.ndarray) -> np.ndarray:
    """Which times (bool, like ``t_ns``) lie within the ground truth's time span."""
    return (t_ns >= gt.t_ns[0]) & (t_ns <= gt.t_ns[-1])


def camera_poses(gt: GroundTruth, t_ns: np.ndarray, T_bc: np.ndarray, source: str | Path
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth camera poses T_wc at times ``t_ns`` (within its span): rotations (N,3,3)
    and centres (N,3)."""
    R_wb, p_wb = interpolate_poses(gt.t_ns, gt.R_wb, gt.p_wb, t_ns, Path(source))
    return R_wb @ T_bc[:3, :3], p_wb + R_wb @ T_bc[:3, 3]


def epipolar_summary(log: dict[str, np.ndarray], frame_t_ns: np.ndarray, gt: GroundTruth,
                     K: np.ndarray, T_bc: np.ndarray, source: str | Path,
                     min_baseline_m: float = 0.05) -> dict:
    """Epipolar errors of the matches in ``log`` (:meth:`EdgeLog.arrays`; frame ids index
    ``frame_t_ns``): :func:`_stats` of all of them, and under ``fresh`` of those into the frame
    being tracked (first predictions, before later rounds refine them).

    Matches whose frames lie outside the ground truth's time span or closer than
    ``min_baseline_m`` are not counted (``matches_used`` says how many were)."""
    src, dst = log["src_id"].astype(np.int64), log["dst_id"].astype(np.int64)
    out: dict = {"matches": int(src.size), "min_baseline_m": min_baseline_m}
    ids = np.unique(np.concatenate([src, dst]))
    ids = ids[inside_groundtruth(gt, frame_t_ns[ids])]
    keep = np.isin(src, ids) & np.isin(dst, ids)
    if ids.size:
        R_wc, p_wc = camera_poses(gt, frame_t_ns[ids], T_bc, source)
        pos = np.searchsorted(ids, np.where(keep, src, ids[0]))
        pod = np.searchsorted(ids, np.where(keep, dst, ids[0]))
        keep &= np.linalg.norm(p_wc[pos] - p_wc[pod], axis=1) >= min_baseline_m
    if not keep.any():
        return out | _stats(np.zeros(0), np.zeros(0)) | {"fresh": {"matches_used": 0}}
    s, d = pos[keep], pod[keep]
    err = epipolar_distances(log["src_uv"][keep].astype(np.float64),
                             log["dst_uv"][keep].astype(np.float64), R_wc[s], p_wc[s],
                             R_wc[d], p_wc[d], K)
    conf = log["confidence"][keep].astype(np.float64)
    fresh = dst[keep] == log["at_id"][keep]
    return out | _stats(err, conf) | {"fresh": _stats(err[fresh], conf[fresh])}


def pair_epipolar(seq: Sequence, frontend: Frontend, gaps: tuple[int, ...] = (1, 2, 4),
                  stride: int = 5, patches: int = 96, calls: int = 4, seed: int = 0,
                  min_baseline_m: float = 0.01, max_frames: int | None = None) -> dict:
    """Epipolar errors (:func:`_stats` per frame gap) of a front end's matches on frame pairs
    (i, i + gap), i every ``stride`` frames, with every start at the source pixel (zero flow)
    and ``calls`` predictions, each started at the last one's targets.

    Unlike :func:`epipolar_summary`, no tracker hands the front end its starts. In tracking
    the start is the reprojection through the current estimate, which lies near the true
    epipolar line, so a front end that moves its targets less toward the image evidence scores
    better there (docs/online_learning.md); here every front end starts alike. Pass a learned
    front end without edge reuse (``edge_reuse_px=0``): each call must read fresh features.
    On a sequence with depth, each gap's ``full`` holds the same statistics of the full 2-D
    error of the matches visible in the target frame (:func:`depth_targets`). With
    ``max_frames`` only the sequence's first frames are read, as a run limited to them."""
    if not gaps or min(gaps) < 1 or stride < 1 or patches < 1 or calls < 1 or \
            (max_frames is not None and max_frames < 1):
        raise ArgumentError("gaps, stride, patches, calls and max_frames must be >= 1")
    gt = seq.groundtruth
    if gt is None:
        raise ArgumentError(f"{seq.path}: no ground truth; the epipolar check needs its poses")
    t_ns = seq.frame_times_ns[:max_frames]
    ok = inside_groundtruth(gt, t_ns)
    R_wc = np.zeros((len(t_ns), 3, 3))
    p_wc = np.zeros((len(t_ns), 3))
    if ok.any():
        R_wc[ok], p_wc[ok] = camera_poses(gt, t_ns[ok], seq.T_bc,
                                           seq.groundtruth_path or seq.path)
    gen = torch.Generator().manual_seed(seed)
    found: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {g: [] for g in gaps}
    full: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {g: [] for g in gaps}
    K = seq.camera.K
    for i in range(0, len(t_ns) - max(gaps), stride):
        ids = sorted({i, *(i + g for g in gaps)})
        depth: dict[int, np.ndarray] = {}
        for f in ids:
            if seq.has_depth:
                frame = seq.frame(f)
                depth[f], image = frame.depth, frame.image
            else:
                image = seq.image(f)
            frontend.add_frame(f, image)
        uv = frontend.select_patches(i, patches, gen).double()
        n = len(uv)
        src = PatchSet(torch.full((n,), i, dtype=torch.long), uv,
                       torch.ones(n, dtype=torch.float64))
        for g in gaps:
            j = i + g
            if not (ok[i] and ok[j]) or np.linalg.norm(p_wc[i] - p_wc[j]) < min_baseline_m:
                continue
            target = uv.clone()
            for _ in range(calls):
                pred = frontend.predict(src, torch.arange(n), torch.full((n,), j), target)
                target = pred.target_uv.double()
            err = epipolar_distances(uv.numpy(), target.numpy(), R_wc[[i] * n], p_wc[[i] * n],
                                     R_wc[[j] * n], p_wc[[j] * n], K)
            conf = pred.confidence.double().mean(-1).numpy()
            found[g].append((err, conf))
            if depth:
                true_uv, seen = depth_targets(depth[i], depth[j], uv.numpy(), R_wc[i], p_wc[i],
                                              R_wc[j], p_wc[j], K)
                full[g].append((np.linalg.norm(target.numpy() - true_uv, axis=1)[seen],
                                conf[seen]))
        for f in ids:
            frontend.remove_frame(f)
    out: dict = {"gaps": {}, "calls": calls, "stride": stride, "patches": patches}
    for g, parts in found.items():
        out["gaps"][str(g)] = _stats(*_joined(parts))
        if seq.has_depth:
            out["gaps"][str(g)]["full"] = _stats(*_joined(full[g]))
    return out


def _joined(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The errors and confidences of all frame pairs, each concatenated."""
    if not parts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate([e for e, _ in parts]), np.concatenate([c for _, c in parts])
