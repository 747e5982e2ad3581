"""Run visual(-inertial) odometry over a sequence: progress, the trajectory, timings."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from tqdm import tqdm

from avio.data.sequence import Sequence
from avio.data.types import ImuNoise
from avio.errors import ConfigError
from avio.frontend.edges import Frontend
from avio.learning.bias_net import BiasNet
from avio.vio.visual_inertial import VioConfig, VisualInertialOdometry
from avio.vio.visual_odometry import VisualOdometry, VoConfig

FRONTENDS = ("learned", "klt")


def make_frontend(name: str, weights: str | Path | None = None, iterations: int = 1,
                  seq: Sequence | None = None,
                  input_size: tuple[int, int] | None = None, encoder_runtime: str = "onnx",
                  edge_reuse_px: float | None = None) -> Frontend:
    """The front end called ``name``: ``learned`` (shipped or given weights, at most
    ``input_size`` pixels seen by the network, its encoder run by ``encoder_runtime``, an
    edge's correlation reused while its start moves at most ``edge_reuse_px``, None: the front
    end's default), ``klt``, or ``oracle`` (exact matches from the ground truth of ``seq``,
    synthetic data only)."""
    if name == "learned":
        from avio.frontend.learned import DEFAULT_EDGE_REUSE_PX, LearnedFrontend

        reuse = DEFAULT_EDGE_REUSE_PX if edge_reuse_px is None else edge_reuse_px
        return LearnedFrontend(weights=weights, iterations=iterations, max_input_size=input_size,
                               encoder_runtime=encoder_runtime, edge_reuse_px=reuse)
    if (weights is not None or iterations != 1 or input_size is not None
            or edge_reuse_px is not None):
        raise ConfigError("--weights, --iterations, --input-size and --edge-reuse-px apply to "
                          "the learned front end only")
    if name == "klt":
        from avio.frontend.klt import KltFrontend

        return KltFrontend()
    if name == "oracle" and seq is not None:
        from avio.frontend.oracle import OracleFrontend

        return OracleFrontend(seq)
    raise ConfigError(f"unknown front end {name!r}; choose from {FRONTENDS}")


def _track(seq: Sequence, tracker: VisualOdometry, max_frames: int | None, progress: bool,
           with_imu: bool) -> dict:
    """Feed the first ``max_frames`` frames of ``seq`` to ``tracker`` (with their IMU for
    VIO); returns the trajectory of every frame, the frame count, wall time and timings."""
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    t_start = time.perf_counter()
    name = f"{'VIO' if with_imu else 'VO'} {tracker.frontend.name}"
    bar = tqdm(range(n), desc=name, file=sys.stderr, disable=not progress, unit="frame")
    for i in bar:
        frame = seq.frame(i)
        if with_imu:
            tracker.track(i, int(frame.t_ns), frame.image, frame.imu)
            if progress and i % 20 == 0:
                bar.set_postfix_str("init " + (tracker.init["kind"] if tracker.init
                                               else "pending"))
        else:
            tracker.track(i, int(frame.t_ns), frame.image)
    wall = time.perf_counter() - t_start
    t_ns, p, R = tracker.trajectory()
    out = {"t_ns": t_ns, "p_wb": p, "R_wb": R, "frames": n, "wall_s": wall,
           "keyframes_in_window": len(tracker.graph), "timing": tracker.times.summary()}
    if tracker.edge_log is not None:
        out["edges"] = tracker.edge_log.arrays()
    return out


def run_visual_odometry(seq: Sequence, frontend: Frontend, config: VoConfig | None = None,
                        max_frames: int | None = None, progress: bool = True,
                        record_edges: bool = False) -> dict:
    """Track ``seq`` (first ``max_frames`` frames); returns the trajectory and timing, and with
    ``record_edges`` the matches the solver used (``edges``: the last round of every 4th frame,
    see EdgeLog)."""
    cam = seq.camera
    vo = VisualOdometry(frontend, cam.intrinsics, seq.T_bc, (cam.width, cam.height), config,
                        record_edges=record_edges)
    return _track(seq, vo, max_frames, progress, with_imu=False)


def imu_params_of(seq: Sequence) -> ImuNoise:
    """The IMU noise of the sequence's ``sensor.yaml`` (the EuRoC-like defaults when it has
    none)."""
    return seq.imu_noise if seq.imu_noise is not None else ImuNoise()


def run_visual_inertial(seq: Sequence, frontend: Frontend, config: VioConfig | None = None,
                        max_frames: int | None = None, progress: bool = True,
                        record_edges: bool = False, bias_net: BiasNet | None = None) -> dict:
    """Track ``seq`` with visual-inertial odometry; returns the metric trajectory of every
    frame, the keyframe states, the initialisation record and timings."""
    cam = seq.camera
    vio = VisualInertialOdometry(frontend, cam.intrinsics, seq.T_bc, (cam.width, cam.height),
                                 imu_params_of(seq), config, bias_net=bias_net,
                                 record_edges=record_edges)
    out = _track(seq, vio, max_frames, progress, with_imu=True)
    out.update(init=vio.init, init_attempts=vio.init_attempts,
               reinitialisations=vio.reinitialisations,
               zero_velocity_frames=vio.zero_velocity_frames, keyframes=vio.keyframes())
    return out
