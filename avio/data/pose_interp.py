"""Ground-truth body poses at arbitrary times (frame times), interpolated between samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from avio.errors import GroundTruthError


def nearest_rows(gt_t_ns: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Index of the ground-truth sample nearest each time ``t_ns`` (the later of two equally
    near); ``gt_t_ns`` sorted and not empty."""
    if len(gt_t_ns) == 1:
        return np.zeros(len(t_ns), dtype=np.intp)
    idx = np.searchsorted(gt_t_ns, t_ns).clip(1, len(gt_t_ns) - 1)
    return np.where(np.abs(gt_t_ns[idx - 1] - t_ns) < np.abs(gt_t_ns[idx] - t_ns), idx - 1, idx)


def interpolate_poses(gt_t_ns: np.ndarray, R: np.ndarray, p: np.ndarray, t_ns: np.ndarray,
                      source: Path) -> tuple[np.ndarray, np.ndarray]:
    """Body poses at times ``t_ns`` from ground truth (linear position, slerp rotation).

    Raises GroundTruthError naming ``source`` when a time lies outside the ground truth."""
    if t_ns.min() < gt_t_ns[0] or t_ns.max() > gt_t_ns[-1]:
        raise GroundTruthError(source, "frame times fall outside the ground-truth time range")
    tq = (t_ns - gt_t_ns[0]).astype(np.float64) * 1e-9
    tg = (gt_t_ns - gt_t_ns[0]).astype(np.float64) * 1e-9
    rot = Slerp(tg, Rotation.from_matrix(R))(tq).as_matrix()
    pos = np.stack([np.interp(tq, tg, p[:, i]) for i in range(3)], -1)
    return rot, pos
