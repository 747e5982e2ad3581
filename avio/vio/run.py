"""Run visual(-inertial) odometry over a sequence: progress, the trajectory, timings."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from tqdm import tqdm

from avio.data.sequence import Sequence
from avio.data.types import ImuNoise
from avio.errors import ImageError
from avio.frontend.edges import Frontend
from avio.learning.bias_net import BiasNet
from avio.learning.online import OnlineLearner
from avio.vio.frontends import FRONTENDS, make_frontend  # noqa: F401 (callers import them here)
from avio.vio.stream import BrokenImages, StreamingVio
from avio.vio.visual_inertial import BiasSource, VioConfig, VisualInertialOdometry
from avio.vio.visual_odometry import VisualOdometry, VoConfig

FrameListener = Callable[[int, VisualOdometry], None]


def combine_listeners(*fns: FrameListener | None) -> FrameListener | None:
    """One frame listener calling each of ``fns`` that is not None (None if none is)."""
    live = [f for f in fns if f is not None]
    if not live:
        return None

    def each(i: int, tracker: VisualOdometry) -> None:
        for f in live:
            f(i, tracker)

    return each


# tracks frame i of the sequence; False when its image was broken and the frame skipped
FrameStep = Callable[[int], bool]


def _track(seq: Sequence, tracker: VisualOdometry, max_frames: int | None, progress: bool,
           step: FrameStep, switches: dict[int, tuple[str, ...]] | None = None,
           on_frame: FrameListener | None = None) -> dict:
    """Feed the first ``max_frames`` frames of ``seq`` to ``tracker`` by ``step`` (with their
    IMU for VIO); returns the trajectory of every frame, the frame count, wall time and timings.
    ``switches``: at frame index i, start learning those modules (an empty tuple: stop).
    ``on_frame(i, tracker)`` is called after frame i is tracked (a listener: viewers, fault
    injection); it must not change the tracker."""
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    t_prepare = time.perf_counter()
    prepare = getattr(tracker.frontend, "prepare", None)
    if prepare is not None:  # model export and warm-up: start-up, not the first frame
        prepare((seq.camera.width, seq.camera.height))
    t_start = time.perf_counter()
    with_imu = isinstance(tracker, VisualInertialOdometry)
    name = f"{'VIO' if with_imu else 'VO'} {tracker.frontend.name}"
    bar = tqdm(range(n), desc=name, file=sys.stderr, disable=not progress, unit="frame")
    tracked = 0
    for i in bar:
        if switches and i in switches:
            if switches[i]:
                tracker.learning.start(switches[i])
            else:
                tracker.learning.stop()
        if not step(i):
            continue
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


def _visual_steps(seq: Sequence, vo: VisualOdometry) -> FrameStep:
    """Frame i of ``seq`` into the visual-only ``vo``; broken images skipped as a stream
    skips them (``BrokenImages``)."""
    broken = BrokenImages()

    def step(i: int) -> bool:
        try:
            vo.track(i, int(seq.frame_times_ns[i]), seq.image(i))
        except ImageError as exc:
            if not broken.skip(exc, first=i == 0):
                raise
            return False
        broken.tracked()
        return True

    return step


def _stream_steps(seq: Sequence, stream: StreamingVio) -> FrameStep:
    """Frame i of ``seq`` into ``stream`` as a live sensor gives it: the IMU up to its first
    sample at or after the frame, then the raw image, read only if the tracker needs it."""
    imu = seq.imu
    fed = 0
    # the IMU times as the stream keeps them (the centered hold's shift), computed once
    imu_t = imu.t_ns + stream.imu_shift_ns if stream.imu_shift_ns else imu.t_ns

    def step(i: int) -> bool:
        nonlocal fed
        t_ns = int(seq.frame_times_ns[i])
        # the IMU up to the image's time on the IMU clock (the stream shifts it by the offset)
        upto = int(np.searchsorted(imu_t, t_ns + stream.time_offset_ns, side="left")) + 1
        if upto > fed:
            stream.add_imu_batch(imu.t_ns[fed:upto], imu.gyro[fed:upto], imu.acc[fed:upto])
            fed = upto
        result = stream.add_image(t_ns, partial(seq.raw_image, i))
        return result is not None and result.tracked

    return step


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
    return _track(seq, vo, max_frames, progress, _visual_steps(seq, vo), switches, on_frame)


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
                        on_frame: FrameListener | None = None, device: str = "cpu") -> dict:
    """Track ``seq`` with visual-inertial odometry; returns the metric trajectory of every
    frame, the keyframe states, the initialisation record and timings. With ``learning`` its
    started modules learn while tracking; ``switches`` start and stop them at frames;
    ``bias_source`` replaces the bias GRU's prediction (learned-bias mode; analysis);
    ``on_frame`` listens to every tracked frame (see ``_track``); ``device``: where the torch
    window solver and the bias GRU run. The frames go through the streaming API
    (``avio.vio.stream``), as a live sensor's would."""
    stream = StreamingVio.build(frontend, seq.undistorter, seq.T_bc, imu_params_of(seq), config,
                                bias_net=bias_net, record_edges=record_edges, learning=learning,
                                bias_source=bias_source, device=device)
    vio = stream.tracker
    out = _track(seq, vio, max_frames, progress, _stream_steps(seq, stream), switches,
                 on_frame)
    out.update(init=vio.init, init_attempts=vio.init_attempts,
               reinitialisations=vio.reinitialisations,
               bootstrap_restarts=vio.bootstrap_restarts,
               zero_velocity_frames=vio.zero_velocity_frames,
               skipped_frames=len(vio.skipped), keyframes=vio.keyframes())
    return out
