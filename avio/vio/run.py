"""Run visual(-inertial) odometry over a sequence: progress, the trajectory, timings."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from tqdm import tqdm

from avio.data.sequence import MAX_SKIPPED_RUN, Sequence
from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError, ImageError
from avio.frontend.edges import Frontend
from avio.imu.preintegration import merge_samples
from avio.learning.bias_net import BiasNet
from avio.learning.online import OnlineLearner
from avio.vio.visual_inertial import BiasSource, VioConfig, VisualInertialOdometry
from avio.vio.visual_odometry import VisualOdometry, VoConfig

log = logging.getLogger(__name__)

FRONTENDS = ("learned", "klt")


def make_frontend(name: str, weights: str | Path | None = None, iterations: int = 1,
                  seq: Sequence | None = None,
                  input_size: tuple[int, int] | None = None, encoder_runtime: str = "onnx",
                  edge_reuse_px: float | None = None, mode: str = "vio") -> Frontend:
    """The front end called ``name``: ``learned`` (shipped or given weights, at most
    ``input_size`` pixels seen by the network, its encoder run by ``encoder_runtime``, an
    edge's correlation reused while its start moves at most ``edge_reuse_px``, None: the
    default of ``mode``), ``klt``, or ``oracle`` (exact matches from the ground truth of
    ``seq``, synthetic data only).

    The reuse is on by default for VIO only (``default_edge_reuse_px``)."""
    if name == "learned":
        from avio.frontend.learned import LearnedFrontend, default_edge_reuse_px

        reuse = default_edge_reuse_px(mode) if edge_reuse_px is None else edge_reuse_px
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


FrameListener = Callable[[int, VisualOdometry], None]


def _track(seq: Sequence, tracker: VisualOdometry, max_frames: int | None, progress: bool,
           with_imu: bool, switches: dict[int, tuple[str, ...]] | None = None,
           on_frame: FrameListener | None = None) -> dict:
    """Feed the first ``max_frames`` frames of ``seq`` to ``tracker`` (with their IMU for
    VIO); returns the trajectory of every frame, the frame count, wall time and timings.
    ``switches``: at frame index i, start learning those modules (an empty tuple: stop).
    ``on_frame(i, tracker)`` is called after frame i is tracked (a listener: viewers, fault
    injection); it must not change the tracker."""
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    t_prepare = time.perf_counter()
    prepare = getattr(tracker.frontend, "prepare", None)
    if prepare is not None:  # model export and warm-up: start-up, not the first frame
        prepare((seq.camera.width, seq.camera.height))
    t_start = time.perf_counter()
    name = f"{'VIO' if with_imu else 'VO'} {tracker.frontend.name}"
    bar = tqdm(range(n), desc=name, file=sys.stderr, disable=not progress, unit="frame")
    pending: ImuSamples | None = None  # IMU of frames skipped since the last tracked one
    skipped = tracked = 0
    for i in bar:
        if switches and i in switches:
            if switches[i]:
                tracker.learning.start(switches[i])
            else:
                tracker.learning.stop()
        imu = seq.imu_for_frame(i)
        if pending is not None:
            imu = merge_samples(pending, imu)
        try:
            if with_imu:  # the tracker reads the image only if it tracks the frame
                tracker.track(i, int(seq.frame_times_ns[i]), partial(seq.image, i), imu)
            else:
                tracker.track(i, int(seq.frame_times_ns[i]), seq.image(i))
        except ImageError as exc:  # broken after opening (e.g. in a bag): skip, keep its IMU
            if i == 0 or skipped >= MAX_SKIPPED_RUN:
                raise
            log.warning("warning: %s; frame skipped", exc)
            pending, skipped = imu, skipped + 1
            continue
        pending, skipped = None, 0
        tracked += 1
        if on_frame is not None:
            on_frame(i, tracker)
        if with_imu and progress and i % 20 == 0:
            bar.set_postfix_str("init " + (tracker.init["kind"] if tracker.init else "pending"))
    wall = time.perf_counter() - t_start
    t_ns, p, R = tracker.trajectory()
    out = {"t_ns": t_ns, "p_wb": p, "R_wb": R, "frames": tracked, "wall_s": wall,
           "prepare_s": t_start - t_prepare,
           "keyframes_in_window": len(tracker.graph), "timing": tracker.times.summary()}
    if tracker.edge_log is not None:
        out["edges"] = tracker.edge_log.arrays()
    return out


def run_visual_odometry(seq: Sequence, frontend: Frontend, config: VoConfig | None = None,
                        max_frames: int | None = None, progress: bool = True,
                        record_edges: bool = False, learning: OnlineLearner | None = None,
                        switches: dict[int, tuple[str, ...]] | None = None,
                        on_frame: FrameListener | None = None) -> dict:
    """Track ``seq`` (first ``max_frames`` frames); returns the trajectory and timing, and with
    ``record_edges`` the matches the solver used (``edges``: the last round of every 4th frame,
    see EdgeLog). With ``learning`` its started modules learn while tracking; ``switches``
    start and stop them at frames; ``on_frame`` listens to every tracked frame (see
    ``_track``)."""
    cam = seq.camera
    vo = VisualOdometry(frontend, cam.intrinsics, seq.T_bc, (cam.width, cam.height), config,
                        record_edges=record_edges, learning=learning)
    return _track(seq, vo, max_frames, progress, with_imu=False, switches=switches,
                  on_frame=on_frame)


def imu_params_of(seq: Sequence) -> ImuNoise:
    """The IMU noise of the sequence's ``sensor.yaml`` (the EuRoC-like defaults when it has
    none)."""
    return seq.imu_noise if seq.imu_noise is not None else ImuNoise()


def run_visual_inertial(seq: Sequence, frontend: Frontend, config: VioConfig | None = None,
                        max_frames: int | None = None, progress: bool = True,
                        record_edges: bool = False, bias_net: BiasNet | None = None,
                        learning: OnlineLearner | None = None,
                        switches: dict[int, tuple[str, ...]] | None = None,
                        bias_source: BiasSource | None = None,
                        on_frame: FrameListener | None = None) -> dict:
    """Track ``seq`` with visual-inertial odometry; returns the metric trajectory of every
    frame, the keyframe states, the initialisation record and timings. With ``learning`` its
    started modules learn while tracking; ``switches`` start and stop them at frames;
    ``bias_source`` replaces the bias GRU's prediction (learned-bias mode; analysis);
    ``on_frame`` listens to every tracked frame (see ``_track``)."""
    cam = seq.camera
    vio = VisualInertialOdometry(frontend, cam.intrinsics, seq.T_bc, (cam.width, cam.height),
                                 imu_params_of(seq), config, bias_net=bias_net,
                                 record_edges=record_edges, learning=learning,
                                 bias_source=bias_source)
    out = _track(seq, vio, max_frames, progress, with_imu=True, switches=switches,
                 on_frame=on_frame)
    out.update(init=vio.init, init_attempts=vio.init_attempts,
               reinitialisations=vio.reinitialisations,
               zero_velocity_frames=vio.zero_velocity_frames,
               skipped_frames=len(vio.skipped), keyframes=vio.keyframes())
    return out
