"""Visual-inertial odometry fed measurements as they arrive: the one entry of a camera driver, a
ROS node and the offline runner (``avio.vio.run``), as OpenVINS's ``feed_measurement_imu`` /
``feed_measurement_camera``.

Call :meth:`StreamingVio.add_imu` (or ``add_imu_batch``) and :meth:`StreamingVio.add_image` in
arrival order; each sensor's timestamps must increase strictly, but images may lag the IMU and
the IMU may come in bursts. An image is processed once an IMU sample at or after its time has
arrived; until then it waits in a queue. Its IMU is cut from the previous frame to it with
interpolated ends by ``avio.data.imu_interp.imu_of_frame``, as ``Sequence.imu_for_frame`` cuts
it, so a stream and a Sequence of the same recording give the same trajectory. An image older
than the first IMU sample can never be propagated to: it is dropped with a warning, as a
Sequence drops frames outside the IMU's span. IMU gaps are not bridged (a Sequence bridges
them on opening). Two clock corrections of the config apply here, on arrival: every image time
gains ``VioConfig.image_time_offset_s`` (the camera-IMU offset; the trajectory then carries IMU
times), and with ``VioConfig.imu_centered_hold`` (the default) every IMU time loses half a
sample period, so that the preintegration's forward hold becomes a midpoint rule.

Return convention: every processed image gives one :class:`StreamResult`. ``add_image`` returns
it, or None while the image waits for IMU (or was dropped); ``add_imu`` and ``add_imu_batch``
return the results of the waiting images they released (usually none). ``on_result``, if given,
is called with every result, whichever call produced it.

Images are raw (distorted, at the calibration's size; grey, BGR(A) or 16 bit as the readers
accept them). An array is checked and undistorted at once (the Sequence's ``Undistorter``); a
callable returning one is read only if the tracker needs the frame (a frame that barely moved is
never read). An ImageError from such a read skips the frame, its IMU handed on to the next one
(``BrokenImages``: never the first frame, at most ``MAX_SKIPPED_RUN`` in a row).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from avio.data.calibration import read_camera_calibration
from avio.data.csv_io import read_imu_noise
from avio.data.images import to_gray8
from avio.data.imu_interp import imu_of_frame
from avio.data.sequence import MAX_SKIPPED_RUN, find_imu_noise
from avio.data.types import ImuNoise, ImuSamples
from avio.data.undistort import Undistorter
from avio.errors import ArgumentError, DataError, ImageError, TimestampError
from avio.frontend.edges import Frontend
from avio.geometry.so3_np import matrix_to_quat_wxyz
from avio.imu.preintegration import merge_samples
from avio.learning.bias_net import BiasNet
from avio.vio.frontends import make_frontend
from avio.vio.visual_inertial import VioConfig, VisualInertialOdometry

log = logging.getLogger(__name__)

#: A raw image, or a function that reads one (called only if the tracker needs the frame).
ImageInput = np.ndarray | Callable[[], np.ndarray]


@dataclass(frozen=True)
class StreamResult:
    """The state at one processed image: the pose T_wb, velocity and biases once initialised
    (None before; the frames before initialisation get poses later, in ``trajectory()``)."""

    frame_id: int  # the tracker's frame id: images processed or skipped so far
    t_ns: int
    initialised: bool
    tracked: bool = True  # False: its image could not be read, the frame was skipped
    R_wb: np.ndarray | None = None  # (3, 3)
    p_wb: np.ndarray | None = None  # (3,)
    v_wb: np.ndarray | None = None  # (3,); None for a frame left out as barely moving
    ba: np.ndarray | None = None  # accelerometer bias (the frame's, else the newest keyframe's)
    bg: np.ndarray | None = None  # gyroscope bias (likewise)

    @property
    def status(self) -> str:
        """``tracking``, ``not initialised yet`` or ``image skipped``."""
        if not self.tracked:
            return "image skipped"
        return "tracking" if self.initialised else "not initialised yet"

    @property
    def T_wb(self) -> np.ndarray | None:
        """The pose as a 4x4 matrix (body to world)."""
        if self.R_wb is None or self.p_wb is None:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R_wb, self.p_wb
        return T

    @property
    def q_wxyz(self) -> np.ndarray | None:
        """The orientation R_wb as a unit quaternion (w, x, y, z)."""
        return None if self.R_wb is None else matrix_to_quat_wxyz(self.R_wb[None])[0]


ResultListener = Callable[[StreamResult], None]


class BrokenImages:
    """The rule for frames whose image cannot be read: skipped with a warning, never the first
    frame and at most ``MAX_SKIPPED_RUN`` in a row (the stream and the visual-only runner)."""

    def __init__(self) -> None:
        self.run = 0

    def skip(self, exc: ImageError, first: bool) -> bool:
        """Count and warn ``exc`` as a skipped frame; False when the caller must raise it."""
        if first or self.run >= MAX_SKIPPED_RUN:
            return False
        log.warning("warning: %s; frame skipped", exc)
        self.run += 1
        return True

    def tracked(self) -> None:
        """A frame was tracked: the run of broken ones ends."""
        self.run = 0


class _ImuLog:
    """The IMU samples received and still needed (from the last frame's time on)."""

    def __init__(self) -> None:
        self._chunks: list[ImuSamples] = []
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def append(self, t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> None:
        """Add samples after checking them all (nothing is added if one is bad)."""
        t = np.asarray(t_ns).reshape(-1)
        g = np.asarray(gyro, dtype=np.float64)
        a = np.asarray(acc, dtype=np.float64)
        if not np.issubdtype(t.dtype, np.integer):
            raise ArgumentError(f"IMU times must be integer nanoseconds, got {t.dtype}")
        if g.shape != (t.size, 3) or a.shape != (t.size, 3):
            raise ArgumentError(f"{t.size} IMU times need gyro and accel of shape ({t.size}, 3), "
                                f"got {g.shape} and {a.shape}")
        t = t.astype(np.int64)
        bad = ~(np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1))
        if bad.any():
            raise DataError("<imu>", f"non-finite IMU sample at {t[np.argmax(bad)]} ns")
        times = t if self.last_ns is None else np.concatenate([[self.last_ns], t])
        late = np.nonzero(np.diff(times) <= 0)[0]
        if late.size:
            k = int(late[0])
            raise TimestampError("<imu>", f"IMU time {times[k + 1]} ns is not after the "
                                          f"previous sample's {times[k]} ns")
        if t.size:
            self._chunks.append(ImuSamples(t, g, a))
            self.first_ns = int(t[0]) if self.first_ns is None else self.first_ns
            self.last_ns = int(t[-1])

    def samples(self) -> ImuSamples:
        """Everything kept, as one record."""
        if len(self._chunks) > 1:
            self._chunks = [ImuSamples(np.concatenate([c.t_ns for c in self._chunks]),
                                       np.concatenate([c.gyro for c in self._chunks]),
                                       np.concatenate([c.acc for c in self._chunks]))]
        return self._chunks[0]

    def forget_before(self, t_ns: int) -> None:
        """Keep only the last sample at or before ``t_ns`` and those after: all that cutting
        from ``t_ns`` on reads."""
        imu = self.samples()
        k = max(int(np.searchsorted(imu.t_ns, t_ns, side="right")) - 1, 0)
        self._chunks = [imu.slice(k, len(imu))]


class StreamingVio:
    """Visual-inertial odometry fed IMU samples and raw images as they arrive (module doc)."""

    def __init__(self, tracker: VisualInertialOdometry, undistorter: Undistorter,
                 on_result: ResultListener | None = None) -> None:
        cam = undistorter.camera
        if (cam.width, cam.height) != tuple(tracker.size):
            raise ArgumentError(f"the undistorted images are {cam.width}x{cam.height} but the "
                                f"tracker expects {tracker.size[0]}x{tracker.size[1]}")
        self.tracker = tracker
        # added to every image time: the camera-IMU offset (VioConfig.image_time_offset_s)
        self.time_offset_ns = int(round(tracker.vcfg.image_time_offset_s * 1e9))
        # added to every IMU time: minus half a sample period with VioConfig.imu_centered_hold
        self.imu_shift_ns = (-int(round(0.5e9 / tracker.params.rate_hz))
                             if tracker.vcfg.imu_centered_hold else 0)
        self.undistorter = undistorter
        self.on_result = on_result
        self.dropped = 0  # images older than the first IMU sample
        self._imu = _ImuLog()
        self._queue: deque[tuple[int, ImageInput]] = deque()
        self._last_image_ns: int | None = None  # the newest image accepted
        self._last_frame_ns: int | None = None  # the newest image processed: the IMU cut's start
        self._pending: ImuSamples | None = None  # IMU of broken frames since the last tracked
        self._broken = BrokenImages()
        self._next_id = 0

    @classmethod
    def build(cls, frontend: Frontend, undistorter: Undistorter, T_bc: np.ndarray,
              imu_noise: ImuNoise, config: VioConfig | None = None,
              on_result: ResultListener | None = None, **tracker_options: object
              ) -> StreamingVio:
        """A stream over a new tracker for the undistorted camera of ``undistorter``;
        ``tracker_options`` go to :class:`VisualInertialOdometry` (``bias_net``, ...)."""
        cam = undistorter.camera
        tracker = VisualInertialOdometry(frontend, cam.intrinsics, T_bc, (cam.width, cam.height),
                                         imu_noise, config, **tracker_options)
        return cls(tracker, undistorter, on_result)

    @classmethod
    def from_calibration(cls, calib: str | Path, *, frontend: str | Frontend = "learned",
                         config: VioConfig | None = None, bias_net: BiasNet | None = None,
                         imu_calib: str | Path | None = None, camera_model: str | None = None,
                         resize: tuple[int, int] | None = None,
                         on_result: ResultListener | None = None) -> StreamingVio:
        """Odometry for the camera of ``calib`` (a EuRoC ``sensor.yaml`` or a Kalibr camchain)
        with the IMU noise of ``imu_calib`` (default: the file found beside the calibration,
        else ``ImuNoise``'s defaults); ``frontend``: ``learned``, ``klt`` or a front end."""
        calib_path = Path(calib)
        calibration = read_camera_calibration(calib_path, camera_model)
        noise_path = Path(imu_calib) if imu_calib is not None else find_imu_noise(None, calib_path)
        noise = read_imu_noise(noise_path) if noise_path is not None else ImuNoise()
        fe = make_frontend(frontend) if isinstance(frontend, str) else frontend
        return cls.build(fe, Undistorter(calibration, resize), calibration.T_bc, noise, config,
                         on_result, bias_net=bias_net)

    # ---------------------------------------------------------------------------- input
    def prepare(self) -> None:
        """Warm the front end up (the learned one's model export) before the first image, so
        that the first frame does not pay for it; optional."""
        prepare = getattr(self.tracker.frontend, "prepare", None)
        if prepare is not None:
            prepare(self.tracker.size)

    def add_imu(self, t_ns: int, gyro: np.ndarray, accel: np.ndarray) -> list[StreamResult]:
        """One IMU sample (rad/s, m/s^2, body frame); returns the results it released."""
        return self.add_imu_batch(np.array([t_ns], dtype=np.int64), np.reshape(gyro, (1, 3)),
                                  np.reshape(accel, (1, 3)))

    def add_imu_batch(self, t_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray
                      ) -> list[StreamResult]:
        """IMU samples (N,), (N, 3), (N, 3) in time order; returns the results they released."""
        if self.imu_shift_ns and np.issubdtype(np.asarray(t_ns).dtype, np.integer):
            t_ns = np.asarray(t_ns, dtype=np.int64) + self.imu_shift_ns  # others: append refuses
        self._imu.append(t_ns, gyro, accel)
        return self._release()

    def add_image(self, t_ns: int, image: ImageInput) -> StreamResult | None:
        """A raw image (or its reader); its result, or None while it waits for IMU (see the
        module doc)."""
        t_ns = int(t_ns) + self.time_offset_ns
        if self._last_image_ns is not None and t_ns <= self._last_image_ns:
            raise TimestampError("<image>", f"image time {t_ns} ns is not after the previous "
                                            f"image's {self._last_image_ns} ns")
        if not callable(image):
            image = self._undistort(image, t_ns)
        self._last_image_ns = t_ns
        self._queue.append((t_ns, image))
        released = self._release()  # an image waits only behind older ones: at most itself
        return released[-1] if released else None

    # --------------------------------------------------------------------------- output
    @property
    def queued(self) -> int:
        """Images waiting for IMU."""
        return len(self._queue)

    @property
    def initialised(self) -> bool:
        """True once visual-inertial alignment (or the static start) has succeeded."""
        return bool(self.tracker.vio_ready)

    @property
    def init(self) -> dict | None:
        """The tracker's initialisation record (None before)."""
        return self.tracker.init

    def keyframes(self) -> list[dict]:
        """Every keyframe's last state (see ``VisualInertialOdometry.keyframes``)."""
        return self.tracker.keyframes()

    def trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns, p_wb, R_wb) of every frame processed so far (the current estimates)."""
        return self.tracker.trajectory()

    # ------------------------------------------------------------------------- internals
    def _undistort(self, raw: ImageInput, t_ns: int) -> np.ndarray:
        """The raw image (read first if a reader) as grey, undistorted and resized."""
        name = f"image at {t_ns} ns"
        raw = raw() if callable(raw) else raw
        return self.undistorter.image(to_gray8(np.asarray(raw), name), name)

    def _covered(self, t_ns: int) -> bool:
        """True once an IMU sample at or after ``t_ns`` has arrived."""
        return self._imu.last_ns is not None and self._imu.last_ns >= t_ns

    def _release(self) -> list[StreamResult]:
        """Process the waiting images that the IMU now covers, oldest first."""
        out = []
        while self._queue and self._covered(self._queue[0][0]):
            t_ns, image = self._queue.popleft()
            if t_ns < self._imu.first_ns:
                self.dropped += 1
                log.warning("warning: image at %d ns is older than the first IMU sample (%d ns); "
                            "dropped", t_ns, self._imu.first_ns)
                continue
            result = self._process(t_ns, image)
            out.append(result)
            if self.on_result is not None:
                self.on_result(result)
        return out

    def _process(self, t_ns: int, image: ImageInput) -> StreamResult:
        imu = imu_of_frame(self._imu.samples(), self._last_frame_ns, t_ns)
        if self._pending is not None:
            imu = merge_samples(self._pending, imu)
        fid = self._next_id
        frame = partial(self._undistort, image, t_ns) if callable(image) else image
        try:
            self.tracker.track(fid, t_ns, frame, imu)
        except ImageError as exc:  # the tracker is as before: skip, hand the IMU on
            if not self._broken.skip(exc, first=self._last_frame_ns is None):
                raise
            self._pending = imu
            self._next_id, self._last_frame_ns = fid + 1, t_ns
            return StreamResult(fid, t_ns, self.initialised, tracked=False)
        self._broken.tracked()
        self._pending = None
        self._next_id, self._last_frame_ns = fid + 1, t_ns
        self._imu.forget_before(t_ns)
        return self._result(fid, t_ns)

    def _result(self, fid: int, t_ns: int) -> StreamResult:
        tr = self.tracker
        if not tr.vio_ready:
            return StreamResult(fid, t_ns, initialised=False)
        R, p = tr.history.resolve(fid, tr.graph.pose_map())
        own = tr.states.get(fid)
        state = own if own is not None else tr.states.get(tr.graph.frame_ids[-1])
        return StreamResult(
            fid, t_ns, True, True, R.numpy().copy(), p.numpy().copy(),
            None if own is None else own.v.copy(),
            None if state is None else state.ba.copy(),
            None if state is None else state.bg.copy())
