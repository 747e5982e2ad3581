"""Run visual odometry over a sequence: progress, trajectory file, ATE against ground truth."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from avio.data.sequence import Sequence
from avio.errors import ConfigError, EvaluationError
from avio.eval.epipolar import epipolar_summary
from avio.eval.metrics import ate, rpe
from avio.eval.trajectory import Trajectory, write_tum
from avio.frontend.edges import Frontend
from avio.vio.visual_odometry import VisualOdometry, VoConfig

FRONTENDS = ("learned", "klt")


def make_frontend(name: str, weights: str | Path | None = None, iterations: int = 1,
                  seq: Sequence | None = None,
                  input_size: tuple[int, int] | None = None) -> Frontend:
    """The front end called ``name``: ``learned`` (shipped or given weights, at most
    ``input_size`` pixels seen by the network), ``klt``, or ``oracle`` (exact matches from the
    ground truth of ``seq``, synthetic data only)."""
    if name == "learned":
        from avio.frontend.learned import LearnedFrontend

        try:
            return LearnedFrontend(weights=weights, iterations=iterations,
                                   max_input_size=input_size)
        except ValueError as exc:
            raise ConfigError(f"learned front end: {exc}") from None
    if weights is not None or iterations != 1 or input_size is not None:
        raise ConfigError("--weights, --iterations and --input-size apply to the learned front "
                          "end only")
    if name == "klt":
        from avio.frontend.klt import KltFrontend

        return KltFrontend()
    if name == "oracle" and seq is not None:
        from avio.frontend.oracle import OracleFrontend

        return OracleFrontend(seq)
    raise ConfigError(f"unknown front end {name!r}; choose from {FRONTENDS}")


def run_visual_odometry(seq: Sequence, frontend: Frontend, config: VoConfig | None = None,
                        max_frames: int | None = None, progress: bool = True,
                        record_edges: bool = False) -> dict:
    """Track ``seq`` (first ``max_frames`` frames); returns the trajectory and timing, and with
    ``record_edges`` the matches the solver used (``edges``: the last round of every 4th frame,
    see EdgeLog)."""
    cam = seq.camera
    vo = VisualOdometry(frontend, cam.intrinsics, seq.T_bc, (cam.width, cam.height), config,
                        record_edges=record_edges)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    t_start = time.perf_counter()
    bar = tqdm(range(n), desc=f"VO {frontend.name}", file=sys.stderr, disable=not progress,
               unit="frame")
    for i in bar:
        frame = seq.frame(i)
        vo.track(i, int(frame.t_ns), frame.image)
    wall = time.perf_counter() - t_start
    t_ns, p, R = vo.trajectory()
    out = {"t_ns": t_ns, "p_wb": p, "R_wb": R, "frames": n, "wall_s": wall,
           "keyframes_in_window": len(vo.graph), "timing": vo.times.summary()}
    if vo.edge_log is not None:
        out["edges"] = vo.edge_log.arrays()
    return out


def evaluate_run(result: dict, seq: Sequence) -> dict | None:
    """ATE (Sim(3) and SE(3)) and 1-m RPE of a run against the sequence's ground truth, and
    the epipolar errors of its matches when they were recorded."""
    if seq.groundtruth is None:
        return None
    gt = Trajectory.from_groundtruth(seq.groundtruth)
    t, p, R = result["t_ns"], result["p_wb"], result["R_wb"]
    out = {"ate_sim3": ate(t, p, R, gt, align="sim3"), "ate_se3": ate(t, p, R, gt, align="se3")}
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
    return out


def save_trajectory(result: dict, path: str | Path) -> Path:
    """The run's trajectory as a TUM file (atomic write)."""
    return write_tum(path, result["t_ns"], result["p_wb"], result["R_wb"])
