"""ATE and RPE of an estimated trajectory against ground truth, computed by ``evo``.

Poses are associated by nearest timestamp (``evo.core.sync.associate_trajectories``, at most
``max_diff_s`` apart), the estimate is aligned to the ground truth with evo's Umeyama
(``se3``: rotation and translation, the metric result; ``sim3``: plus scale, for scale-free
comparisons; ``none``), then evo's APE/RPE statistics of the translation error are returned.
"""

from __future__ import annotations

import copy
from typing import Literal

import numpy as np
from evo.core import filters, geometry, metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.core.units import Unit

from avio.errors import ConfigError, EvaluationError
from avio.eval.trajectory import Trajectory, check_poses
from avio.geometry.so3_np import matrix_to_quat_wxyz

Align = Literal["se3", "sim3", "none"]


def to_evo(t_ns: np.ndarray, p: np.ndarray, R: np.ndarray | None) -> PoseTrajectory3D:
    """An evo trajectory (timestamps in seconds); identity orientations when R is None."""
    check_poses(t_ns, p, R)
    n = len(t_ns)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if R is None else matrix_to_quat_wxyz(np.asarray(R))
    return PoseTrajectory3D(
        positions_xyz=np.asarray(p, dtype=np.float64),
        orientations_quat_wxyz=q,
        timestamps=np.asarray(t_ns, dtype=np.int64).astype(np.float64) * 1e-9,
    )


def associate_and_align(
    est_t_ns: np.ndarray,
    est_p: np.ndarray,
    est_R: np.ndarray | None,
    gt: Trajectory,
    align: Align = "se3",
    max_diff_s: float = 0.01,
) -> tuple[PoseTrajectory3D, PoseTrajectory3D, dict]:
    """(ground truth, aligned estimate) as associated evo trajectories, and the alignment."""
    if align not in ("se3", "sim3", "none"):
        raise ConfigError(f"align must be 'se3', 'sim3' or 'none', got {align!r}")
    ref = to_evo(gt.t_ns, gt.p_wb, gt.R_wb)
    est = to_evo(est_t_ns, est_p, est_R)
    try:
        ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff_s)
    except sync.SyncException as exc:
        raise EvaluationError(
            f"no estimated pose matches the ground truth in time ({exc})"
        ) from None
    n = est.num_poses
    needed = {"none": 1, "se3": 3, "sim3": 3}[align]
    if n < needed:
        raise EvaluationError(f"{n} associated poses, {align} alignment needs {needed}")
    R_a, t_a, s = np.eye(3), np.zeros(3), 1.0
    if align != "none":
        est = copy.deepcopy(est)
        try:
            R_a, t_a, s = est.align(ref, correct_scale=align == "sim3")
        except geometry.GeometryException as exc:  # e.g. a (nearly) motionless estimate
            raise EvaluationError(f"{align} alignment of {n} poses failed: {exc}") from None
    info = {"rotation": np.asarray(R_a).tolist(), "translation": np.asarray(t_a).tolist()}
    info.update(scale=float(s), n=int(n), align=align)
    return ref, est, info


def _stats(metric: metrics.PE) -> dict:
    st = metric.get_all_statistics()
    return {k: float(st[k]) for k in ("rmse", "mean", "median", "std", "min", "max")}


def ate(
    est_t_ns: np.ndarray,
    est_p: np.ndarray,
    est_R: np.ndarray | None,
    gt: Trajectory,
    align: Align = "se3",
    max_diff_s: float = 0.01,
) -> dict:
    """Absolute trajectory error (translation, metres): rmse, mean, median, std, min, max,
    plus scale, n (associated poses), align, and the alignment rotation/translation.

    ``gt`` is anything with ``t_ns``, ``p_wb``, ``R_wb`` (a GroundTruth or a Trajectory).
    """
    ref, est, info = associate_and_align(est_t_ns, est_p, est_R, gt, align, max_diff_s)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return {**_stats(ape), **info}


def rpe(
    est_t_ns: np.ndarray,
    est_p: np.ndarray,
    est_R: np.ndarray,
    gt: Trajectory,
    delta: float = 1.0,
    delta_unit: Literal["m", "frames"] = "m",
    relation: Literal["translation", "rotation_deg"] = "translation",
    align: Align = "se3",
    max_diff_s: float = 0.01,
) -> dict:
    """Relative pose error over pose pairs ``delta`` metres (or frames) apart, as evo's RPE.

    Translation error in metres, or rotation angle in degrees. Rigid alignment does not change
    it; ``sim3`` rescales the estimate first (for scale-free methods).
    """
    units = {"m": Unit.meters, "frames": Unit.frames}
    relations = {
        "translation": metrics.PoseRelation.translation_part,
        "rotation_deg": metrics.PoseRelation.rotation_angle_deg,
    }
    if delta_unit not in units or relation not in relations:
        raise ConfigError(f"bad delta_unit {delta_unit!r} or relation {relation!r}")
    ref, est, info = associate_and_align(est_t_ns, est_p, est_R, gt, align, max_diff_s)
    metric = metrics.RPE(relations[relation], delta=delta, delta_unit=units[delta_unit])
    try:
        metric.process_data((ref, est))
    except (metrics.MetricsException, filters.FilterException) as exc:
        raise EvaluationError(f"RPE over delta={delta} {delta_unit}: {exc}") from None
    return {**_stats(metric), **info, "pairs": int(len(metric.error))}
