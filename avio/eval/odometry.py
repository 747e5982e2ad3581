"""Evaluation of an odometry run: ATE / RPE against ground truth, epipolar errors, TUM file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from avio.data.sequence import Sequence
from avio.errors import EvaluationError
from avio.eval.anchoring import start_anchoring
from avio.eval.epipolar import epipolar_summary
from avio.eval.metrics import ate, rpe
from avio.eval.trajectory import Trajectory, write_tum
from avio.geometry.so3_np import matrix_to_quat_wxyz
from avio.io_utils import atomic_write_text


def evaluate_run(result: dict, seq: Sequence) -> dict | None:
    """ATE (Sim(3) and SE(3); for VIO also SE(3) from the initialisation on, aligned on those
    poses alone) and 1-m RPE of a run against the sequence's ground truth, and the epipolar
    errors of its matches when they were recorded (with depth also how much of their starts'
    error they keep, :mod:`avio.eval.anchoring`)."""
    if seq.groundtruth is None:
        return None
    gt = Trajectory.from_groundtruth(seq.groundtruth)
    t, p, R = result["t_ns"], result["p_wb"], result["R_wb"]
    out = {"ate_sim3": ate(t, p, R, gt, align="sim3"), "ate_se3": ate(t, p, R, gt, align="se3")}
    init = result.get("init")
    if init is not None and "t_ns" in init:  # VIO: the poses from the initialisation on
        keep = t >= init["t_ns"]
        if keep.sum() >= 3:
            out["ate_se3_from_init"] = ate(t[keep], p[keep], R[keep], gt, align="se3")
    span = (gt.t_ns >= t[0]) & (gt.t_ns <= t[-1])
    path = float(np.linalg.norm(np.diff(gt.p_wb[span], axis=0), axis=1).sum())
    out["groundtruth_path_m"] = path
    if path > 2.0:
        try:  # evo picks pose pairs 1 m apart along the estimate: none if it collapsed
            out["rpe_1m_sim3"] = rpe(t, p, R, gt, delta=1.0, align="sim3")
        except EvaluationError as exc:
            out["rpe_1m_sim3"] = {"rmse": float("nan"), "error": str(exc)}
    if "edges" in result:
        out["epipolar"] = epipolar_summary(result["edges"], seq.frame_times_ns, seq.groundtruth,
                                           seq.camera.K, seq.T_bc, seq.groundtruth_path)
        if seq.has_depth:  # synthetic: the true targets, so the error along the line too
            out["anchoring"] = start_anchoring(result["edges"], seq.frame_times_ns,
                                               seq.groundtruth, seq.camera.K, seq.T_bc,
                                               lambda i: seq.frame(i).depth,
                                               seq.groundtruth_path)
    return out


def save_trajectory(result: dict, path: str | Path) -> Path:
    """The run's trajectory as a TUM file (atomic write)."""
    return write_tum(path, result["t_ns"], result["p_wb"], result["R_wb"])


def write_keyframes(path: str | Path, keyframes: list[dict]) -> Path:
    """Keyframe states as CSV (atomic): time, position, quaternion (x y z w), velocity, biases."""
    cols = ["t_s", "frame", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz",
            "ba_x", "ba_y", "ba_z", "bg_x", "bg_y", "bg_z", "still"]
    lines = [",".join(cols)]
    for k in sorted(keyframes, key=lambda k: k["t_ns"]):
        w, x, y, z = matrix_to_quat_wxyz(np.asarray(k["R"])[None])[0]
        vals = [*k["p"], x, y, z, w, *k["v"], *k["ba"], *k["bg"]]
        lines.append(f"{k['t_ns'] * 1e-9:.9f},{k['frame']}," + ",".join(f"{v:.9g}" for v in vals)
                     + f",{int(k['still'])}")
    path = Path(path)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
