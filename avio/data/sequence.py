"""One interface over ASL folders (EuRoC, TUM-VI, synthetic) and ROS1 / ROS 2 bags:
``open_sequence``.

A :class:`Sequence` holds the timestamps, the IMU log, the calibration and the ground truth;
images are read, undistorted and resized only when a frame is asked for (full sequences are
gigabytes). Each :class:`~avio.data.types.Frame` carries the IMU samples since the previous
frame with both boundary samples interpolated (``avio.data.imu_interp.imu_between``), so the
intervals of consecutive frames tile time exactly.

Which frames a sequence exposes: only those whose timestamp lies within the IMU's time span
(a frame before the first or after the last IMU sample cannot be propagated to), then
``start:stop`` over those. The first exposed frame carries a single IMU sample, interpolated at
its own time. On opening, the IMU is checked over the frames' time span: gaps up to
``max_imu_gap_s`` are bridged by interpolation with a warning, a longer one is an ImuGapError,
and every frame interval holds at least one sample.

Faults repaired with a warning (``warning: <file>: <problem>`` on the ``avio.data`` logger) rather
than stopping the run, as a VIO user expects: an image that is missing, truncated, corrupt or of
another size than the rest is skipped (every image is checked at opening; at most
``MAX_SKIPPED_FRACTION`` of the frames and ``MAX_SKIPPED_RUN`` in a row, else an ImageError); a
frame repeating the previous frame's timestamp is dropped; the IMU's own faults are in
``avio.data.imu_repair``. Images that mostly do not match the calibration's resolution are a
CalibrationError naming the calibration.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import numpy as np

from avio.data.calibration import CameraCalibration, read_camera_calibration
from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise, read_yaml
from avio.data.images import check_image_file, read_png, to_gray8
from avio.data.imu_interp import imu_of_frame
from avio.data.imu_repair import bridge_gaps, warn
from avio.data.rosbag import RosbagSource, bag_path
from avio.data.types import Frame, GroundTruth, ImuNoise, ImuSamples, PinholeCamera
from avio.data.undistort import Undistorter
from avio.errors import (
    CalibrationError,
    ConfigError,
    DataError,
    ImageError,
    ImuGapError,
    TimestampError,
)

#: IMU gaps up to this long are bridged (avio.data.imu_repair); longer ones are an ImuGapError.
DEFAULT_MAX_IMU_GAP_S = 0.25
#: Frames whose image is missing, corrupt or of the wrong size are skipped with a warning while
#: they are at most this fraction of the frames and at most this many in a row.
MAX_SKIPPED_FRACTION = 0.05
MAX_SKIPPED_RUN = 3


class FrameSource(Protocol):
    """What a container (ASL folder, ROS bag) provides; :class:`Sequence` does the rest."""

    path: Path  # the folder or bag, for messages
    times_ns: np.ndarray  # (M,) int64 raw frame times, strictly increasing
    imu: ImuSamples
    imu_path: Path  # the file the IMU came from, for messages
    has_depth: bool

    def read_image(self, k: int) -> np.ndarray:
        """Raw frame ``k`` as (H, W) uint8."""

    def iter_images(self, ks: np.ndarray) -> Iterator[np.ndarray]:
        """Raw frames ``ks`` (increasing) in order, as efficiently as the container allows."""

    def read_depth(self, k: int) -> np.ndarray:
        """Raw depth of frame ``k`` as (H, W) float32 metres (0 = invalid)."""

    def check_depth(self, ks: np.ndarray) -> None:
        """TimestampError unless frames ``ks`` all have a depth map (no-op without depth)."""

    def image_name(self, k: int) -> str:
        """Where frame ``k`` comes from, for messages."""

    def close(self) -> None:
        """Release open files."""


def _read_file_list(csv_path: Path) -> tuple[np.ndarray, list[str]]:
    """ASL ``data.csv`` of an image stream: timestamps [ns] and file names, increasing."""
    if not csv_path.is_file():
        raise DataError(csv_path, "file not found")
    try:
        text = csv_path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(csv_path, f"not a text CSV file ({exc.reason})") from None
    times, names = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < 2 or not parts[1]:
            raise DataError(csv_path, f"line {lineno}: expected 'timestamp,filename'")
        try:
            times.append(int(parts[0]))
            np.int64(times[-1])
        except (ValueError, OverflowError):
            raise DataError(
                csv_path, f"line {lineno}: timestamp {parts[0]!r} is not an integer"
            ) from None
        names.append(parts[1])
    if not times:
        raise DataError(csv_path, "no data rows")
    t = np.asarray(times, dtype=np.int64)
    bad = np.nonzero(np.diff(t) < 0)[0]
    if bad.size:
        i = int(bad[0])
        raise TimestampError(
            csv_path, f"timestamps not increasing at entry {i + 2}: {t[i]} then {t[i + 1]}"
        )
    dup = np.nonzero(np.diff(t) == 0)[0] + 1
    if dup.size:
        warn(csv_path, f"dropped {dup.size} entries repeating the previous timestamp "
                       f"(first: entry {dup[0] + 1}, {names[dup[0]]})")
        keep = np.ones(t.size, dtype=bool)
        keep[dup] = False
        t, names = t[keep], [n for n, k in zip(names, keep, strict=True) if k]
    return t, names


class AslFolderSource:
    """An ASL folder (``mav0/cam0``, ``mav0/imu0``, optional ``mav0/depth0``)."""

    def __init__(self, root: Path) -> None:
        self.path = root
        self.mav0 = asl_mav0(root)
        cam = self.mav0 / "cam0"
        self.times_ns, names = _read_file_list(cam / "data.csv")
        self._images = [cam / "data" / n for n in names]
        self.image_problems: dict[int, str] = {}
        self.image_sizes: dict[int, tuple[int, int]] = {}
        for k, image_path in enumerate(self._images):
            problem, size = check_image_file(image_path)
            if problem is not None:
                self.image_problems[k] = problem
            elif size is not None:
                self.image_sizes[k] = size
        self.imu_path = self.mav0 / "imu0" / "data.csv"
        self.imu = read_imu_csv(self.imu_path)
        depth = self.mav0 / "depth0"
        self.has_depth = (depth / "data.csv").is_file()
        self._depth: dict[int, Path] = {}
        self.depth_scale = 1.0
        if self.has_depth:
            self._open_depth(depth)

    def _open_depth(self, depth: Path) -> None:
        yaml_path = depth / "sensor.yaml"
        data = read_yaml(yaml_path)
        try:
            self.depth_scale = float(data["depth_scale"])
        except KeyError:
            raise CalibrationError(yaml_path, "missing key 'depth_scale'") from None
        except (TypeError, ValueError, OverflowError):
            raise CalibrationError(
                yaml_path, f"depth_scale is not numeric: {data['depth_scale']!r}"
            ) from None
        if not self.depth_scale > 0:
            raise CalibrationError(
                yaml_path, f"depth_scale must be positive, got {self.depth_scale}"
            )
        t, names = _read_file_list(depth / "data.csv")
        by_time = dict(zip(t.tolist(), names, strict=True))
        for k, tk in enumerate(self.times_ns.tolist()):
            if tk in by_time:
                self._depth[k] = depth / "data" / by_time[tk]

    def check_depth(self, ks: np.ndarray) -> None:
        if not self.has_depth:
            return
        missing = [int(k) for k in ks if int(k) not in self._depth]
        if missing:
            raise TimestampError(
                self.mav0 / "depth0" / "data.csv",
                f"{len(missing)} frames have no depth map with the same timestamp "
                f"(first: {self.times_ns[missing[0]]})",
            )

    def read_image(self, k: int) -> np.ndarray:
        return to_gray8(read_png(self._images[k]), self._images[k])

    def iter_images(self, ks: np.ndarray) -> Iterator[np.ndarray]:
        for k in ks:
            yield self.read_image(int(k))

    def read_depth(self, k: int) -> np.ndarray:
        path = self._depth[k]
        raw = read_png(path)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise ImageError(
                path, f"depth must be a 16-bit single-channel PNG, got {raw.dtype} {raw.shape}"
            )
        return raw.astype(np.float32) / np.float32(self.depth_scale)

    def image_name(self, k: int) -> str:
        return str(self._images[k])

    def close(self) -> None:
        pass


def _check_resolution(source: FrameSource, calib: CameraCalibration) -> None:
    """CalibrationError unless most images have the calibration's size (found at opening); the
    few that differ become unusable frames (``image_problems``)."""
    sizes: dict[int, tuple[int, int]] = getattr(source, "image_sizes", {})
    if not sizes:
        return
    values, counts = np.unique(np.array(list(sizes.values())), axis=0, return_counts=True)
    common = tuple(int(v) for v in values[int(np.argmax(counts))])
    want = (calib.width, calib.height)
    if common != want:
        k = next(k for k, s in sizes.items() if s == common)
        raise CalibrationError(
            calib.source, f"resolution {want[0]}x{want[1]} does not match the images, which "
                          f"are {common[0]}x{common[1]} (e.g. {source.image_name(k)})")
    for k, s in sizes.items():
        if s != want:
            source.image_problems[k] = (f"is {s[0]}x{s[1]} but the calibration "
                                        f"({calib.source}) says {want[0]}x{want[1]}")


def _skip_unusable(source: FrameSource, chosen: np.ndarray) -> np.ndarray:
    """``chosen`` without the frames whose image is unusable (warned), or an ImageError when
    more than ``MAX_SKIPPED_FRACTION`` of them or a run of over ``MAX_SKIPPED_RUN`` are bad."""
    problems: dict[int, str] = getattr(source, "image_problems", {})
    bad = np.array([k for k in chosen.tolist() if k in problems], dtype=np.int64)
    if bad.size == 0:
        return chosen
    first = int(bad[0])
    run = _longest_run(bad)
    if bad.size > MAX_SKIPPED_FRACTION * chosen.size or run > MAX_SKIPPED_RUN:
        raise ImageError(
            source.image_name(first),
            f"{problems[first]} ({bad.size} of {chosen.size} images unusable, {run} in a row; "
            f"at most {MAX_SKIPPED_FRACTION:.0%} and {MAX_SKIPPED_RUN} in a row are skipped)")
    for k in bad.tolist():
        warn(source.image_name(k), f"{problems[k]}; frame skipped")
    return chosen[~np.isin(chosen, bad)]


def _longest_run(ks: np.ndarray) -> int:
    """Length of the longest run of consecutive integers in the sorted ``ks`` (non-empty)."""
    breaks = np.nonzero(np.diff(ks) != 1)[0]
    edges = np.concatenate([[-1], breaks, [ks.size - 1]])
    return int(np.diff(edges).max())


def asl_mav0(root: Path) -> Path:
    """The ``mav0`` folder of an ASL sequence given its root or ``mav0`` itself."""
    if (root / "mav0" / "cam0").is_dir():
        return root / "mav0"
    if (root / "cam0").is_dir():
        return root
    raise DataError(root, "not an ASL sequence folder (no mav0/cam0)")


def find_calibration(root: Path) -> Path:
    """Default calibration of an ASL folder: a Kalibr camchain if shipped, else cam0/sensor.yaml.

    TUM-VI ships ``dso/camchain.yaml`` (the authoritative equidistant calibration); EuRoC and
    the synthetic sequences ship ``mav0/cam0/sensor.yaml``.
    """
    mav0 = asl_mav0(root)
    for cand in (mav0.parent / "dso" / "camchain.yaml", mav0.parent / "camchain.yaml"):
        if cand.is_file():
            return cand
    sensor = mav0 / "cam0" / "sensor.yaml"
    if not sensor.is_file():
        raise CalibrationError(sensor, "file not found (pass calib= a sensor.yaml or camchain)")
    return sensor


def find_groundtruth(mav0: Path) -> Path | None:
    """EuRoC ``state_groundtruth_estimate0`` or TUM-VI ``mocap0`` data.csv, if present."""
    for name in ("state_groundtruth_estimate0", "mocap0"):
        cand = mav0 / name / "data.csv"
        if cand.is_file():
            return cand
    return None


def find_imu_noise(mav0: Path | None, calib_path: Path) -> Path | None:
    """IMU noise file: ``mav0/imu0/sensor.yaml``, or beside the calibration (Kalibr/TUM-VI)."""
    cands = []
    if mav0 is not None:
        cands.append(mav0 / "imu0" / "sensor.yaml")
    cands += [
        calib_path.parent.parent / "imu0" / "sensor.yaml",  # a EuRoC cam0/sensor.yaml
        calib_path.parent / "imu_config.yaml",  # TUM-VI dso/
        calib_path.parent / "imu.yaml",  # Kalibr
    ]
    return next((c for c in cands if c.is_file()), None)


class Sequence:
    """A calibrated, undistorted image stream with its IMU and ground truth (see module doc)."""

    def __init__(
        self,
        source: FrameSource,
        calib: CameraCalibration,
        *,
        resize: tuple[int, int] | None = None,
        groundtruth: GroundTruth | None = None,
        groundtruth_path: Path | None = None,
        imu_noise: ImuNoise | None = None,
        max_imu_gap_s: float | None = DEFAULT_MAX_IMU_GAP_S,
        start: int = 0,
        stop: int | None = None,
    ) -> None:
        self._source = source
        self.path: Path = source.path
        self.calibration = calib
        self.raw_camera_model: str = calib.camera_model
        self._undistort = Undistorter(calib, resize)
        self.camera: PinholeCamera = self._undistort.camera
        self.T_bc: np.ndarray = calib.T_bc.copy()
        self.imu: ImuSamples = source.imu
        self.imu_noise = imu_noise
        self.groundtruth = groundtruth
        self.groundtruth_path = groundtruth_path
        self.max_imu_gap_s = max_imu_gap_s
        t_imu = self.imu.t_ns
        inside = np.nonzero((source.times_ns >= t_imu[0]) & (source.times_ns <= t_imu[-1]))[0]
        if inside.size == 0:
            raise TimestampError(
                source.imu_path,
                f"no frame lies within the IMU's time span [{t_imu[0]}, {t_imu[-1]}] ns "
                f"(frames span [{source.times_ns[0]}, {source.times_ns[-1]}] ns)",
            )
        self.frames_outside_imu = int(source.times_ns.size - inside.size)
        if self.frames_outside_imu:
            warn(source.imu_path, f"{self.frames_outside_imu} of {source.times_ns.size} frames "
                                  "lie outside the IMU's time span and are not used")
        for name, val in (("start", start), ("stop", stop)):
            if val is not None and not isinstance(val, int | np.integer):
                raise ConfigError(f"{name} must be an integer, got {val!r}")
        _check_resolution(source, calib)
        bad = getattr(source, "image_problems", {})
        usable = inside[~np.isin(inside, list(bad))] if bad else inside
        chosen = usable[start:stop]
        if chosen.size:  # every frame in the chosen span, the unusable ones at its ends too
            lo = chosen[0] if start else inside[0]
            hi = inside[-1] if stop is None or stop >= usable.size else chosen[-1]
            chosen = inside[(inside >= lo) & (inside <= hi)]
        self._raw = _skip_unusable(source, chosen)
        self.frames_skipped = int(chosen.size - self._raw.size)
        if self._raw.size == 0:
            raise ConfigError(
                f"start={start}, stop={stop} selects no frame of {inside.size} within the IMU span"
            )
        self.frame_times_ns: np.ndarray = source.times_ns[self._raw]
        self._check_imu()
        source.check_depth(self._raw)

    # --- checks -------------------------------------------------------------------------------
    def _check_imu(self) -> None:
        t0, t1 = int(self.frame_times_ns[0]), int(self.frame_times_ns[-1])
        if self.max_imu_gap_s is not None:
            if not self.max_imu_gap_s > 0:
                raise ConfigError(
                    f"max_imu_gap_s must be positive or None, got {self.max_imu_gap_s}"
                )
            self.imu = bridge_gaps(self._source.imu_path, self.imu, t0, t1,
                                   self.max_imu_gap_s * 1e9)
        t = self.imu.t_ns
        if self.max_imu_gap_s is not None:
            i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
            i1 = int(np.searchsorted(t, t1, side="left"))
            seg = t[i0 : i1 + 1]
            gaps = np.diff(seg)
            limit = self.max_imu_gap_s * 1e9
            if gaps.size and gaps.max() > limit:
                j = int(np.argmax(gaps))
                raise ImuGapError(
                    self._source.imu_path,
                    f"IMU gap of {gaps[j] * 1e-9:.4f} s between samples {seg[j]} and {seg[j + 1]} "
                    f"exceeds max_imu_gap_s={self.max_imu_gap_s}",
                )
        ft = self.frame_times_ns
        counts = np.searchsorted(t, ft[1:], side="right") - np.searchsorted(t, ft[:-1], side="left")
        empty = np.nonzero(counts == 0)[0]
        if empty.size:
            i = int(empty[0])
            raise ImuGapError(
                self._source.imu_path,
                f"no IMU sample between frames {i} and {i + 1} ({ft[i]} to {ft[i + 1]} ns)",
            )

    # --- access -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._raw.size)

    def __enter__(self) -> Sequence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the container's open files (bags keep one open)."""
        self._source.close()

    @property
    def has_depth(self) -> bool:
        """True for sequences with a ``depth0`` stream (synthetic ones)."""
        return bool(self._source.has_depth)

    def imu_for_frame(self, i: int) -> ImuSamples:
        """IMU from frame ``i - 1`` to frame ``i`` with interpolated ends; one sample for i = 0."""
        prev = None if i == 0 else int(self.frame_times_ns[i - 1])
        return imu_of_frame(self.imu, prev, int(self.frame_times_ns[i]))

    def _make_frame(self, i: int, raw_image: np.ndarray) -> Frame:
        k = int(self._raw[i])
        name = self._source.image_name(k)
        image = self._undistort.image(raw_image, name)
        depth = None
        if self._source.has_depth:
            depth = self._undistort.depth(self._source.read_depth(k), name)
        return Frame(
            i,
            int(self.frame_times_ns[i]),
            image,
            self.imu_for_frame(i),
            depth,
            extras={"source_index": k, "source": name},
        )

    def _index(self, i: int) -> int:
        """``i`` as a 0-based frame index (negative counts from the end), or IndexError."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for a sequence of {n} frames")
        return i % n

    def frame(self, i: int) -> Frame:
        """Frame ``i`` (0-based within this sequence; negative counts from the end)."""
        i = self._index(i)
        return self._make_frame(i, self._source.read_image(int(self._raw[i])))

    def image(self, i: int) -> np.ndarray:
        """The undistorted image of frame ``i`` alone (as :meth:`frame`): no depth, no IMU. What
        a tracker reads once it knows it needs the frame."""
        k = int(self._raw[self._index(i)])
        return self._undistort.image(self._source.read_image(k), self._source.image_name(k))

    def raw_image(self, i: int) -> np.ndarray:
        """The image of frame ``i`` as recorded (grey, not undistorted): what a live camera
        hands to the streaming API (``avio.vio.stream``), which undistorts it by
        :attr:`undistorter`."""
        return self._source.read_image(int(self._raw[self._index(i)]))

    @property
    def undistorter(self) -> Undistorter:
        """The undistortion (and resize) of this sequence's raw images."""
        return self._undistort

    def __iter__(self) -> Iterator[Frame]:
        for i, raw in enumerate(self._source.iter_images(self._raw)):
            yield self._make_frame(i, raw)

    # --- summary ------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Facts about the sequence as a JSON-ready dict (what ``inspect_sequence`` prints)."""
        ft = self.frame_times_ns
        t0, t1 = int(ft[0]), int(ft[-1])
        dt_cam = np.diff(ft)
        lo = int(np.searchsorted(self.imu.t_ns, t0, side="left"))
        hi = int(np.searchsorted(self.imu.t_ns, t1, side="right"))
        dt_imu = np.diff(self.imu.t_ns[lo:hi])
        cam = self.camera
        calib = self.calibration
        out = {
            "path": str(self.path),
            "frames": len(self),
            "frames_outside_imu": self.frames_outside_imu,
            "frames_skipped": self.frames_skipped,
            "start_time_ns": t0,
            "end_time_ns": t1,
            "duration_s": (t1 - t0) * 1e-9,
            "camera_hz": _rate(dt_cam),
            "imu_hz": _rate(dt_imu),
            "imu_samples": int(hi - lo),
            "resolution": [cam.width, cam.height],
            "raw_resolution": [calib.width, calib.height],
            "camera_model": self.raw_camera_model,
            "distortion": calib.distortion.tolist(),
            "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy],
            "raw_intrinsics": [calib.fx, calib.fy, calib.cx, calib.cy],
            "calibration": str(calib.source),
            "has_depth": self.has_depth,
            "has_imu_noise": self.imu_noise is not None,
            "has_groundtruth": self.groundtruth is not None,
            "groundtruth": None if self.groundtruth_path is None else str(self.groundtruth_path),
            "path_length_m": None,
            "groundtruth_has_biases": None,
        }
        if self.groundtruth is not None:
            out["path_length_m"] = path_length(self.groundtruth, t0, t1)
            out["groundtruth_has_biases"] = self.groundtruth.has_biases
        return out


def _rate(dt_ns: np.ndarray) -> float | None:
    """Rate in Hz from the median sample spacing (robust to a few dropped samples)."""
    if dt_ns.size == 0:
        return None
    return float(1e9 / np.median(dt_ns))


def path_length(gt: GroundTruth, t0_ns: int, t1_ns: int) -> float:
    """Length in metres of the ground-truth path between two times (0 if under two poses)."""
    m = (gt.t_ns >= t0_ns) & (gt.t_ns <= t1_ns)
    p = gt.p_wb[m]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def open_sequence(
    path: str | Path,
    *,
    calib: str | Path | None = None,
    camera_model: str | None = None,
    resize: tuple[int, int] | None = None,
    groundtruth: str | Path | None = None,
    imu_calib: str | Path | None = None,
    max_imu_gap_s: float | None = DEFAULT_MAX_IMU_GAP_S,
    start: int = 0,
    stop: int | None = None,
    image_topic: str | None = None,
    imu_topic: str | None = None,
    gt_topic: str | None = None,
) -> Sequence:
    """Open an ASL folder or a ROS bag (which needs ``calib``) as a :class:`Sequence`.

    A bag is a ROS1 ``.bag``, a ROS 2 bag folder (with ``metadata.yaml``) or its ``.db3`` /
    ``.mcap`` file. ``camera_model`` ('radtan' or 'equidistant') overrides the distortion model
    of the file; ``resize`` is the output (width, height); ``groundtruth`` a CSV/TUM file
    (default: the folder's own); ``imu_calib`` an IMU noise YAML (default: found beside the
    data). Bags only: ``image_topic`` / ``imu_topic`` (default: the bag's only image / IMU
    topic) and ``gt_topic``, a pose topic read as the ground truth.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(path, "no such file or folder")
    if gt_topic is not None and groundtruth is not None:
        raise ConfigError("give the ground truth once: groundtruth (a file) or gt_topic")
    mav0: Path | None = None
    bag = bag_path(path)
    if bag is not None:
        if calib is None:
            raise CalibrationError(
                path, "a ROS bag carries no calibration: pass calib (--calib), a sensor.yaml"
            )
        source: FrameSource = RosbagSource(bag, image_topic=image_topic, imu_topic=imu_topic)
    elif path.is_file():
        raise DataError(path, "expected an ASL folder, a ROS 2 bag folder or a "
                              ".bag / .db3 / .mcap file")
    else:
        mav0 = asl_mav0(path)
        source = AslFolderSource(path)
    try:
        calib_path = Path(calib) if calib is not None else find_calibration(path)
        calibration = read_camera_calibration(calib_path, camera_model)
        gt_path = Path(groundtruth) if groundtruth is not None else None
        if gt_path is None and mav0 is not None:
            gt_path = find_groundtruth(mav0)
        gt = read_groundtruth(gt_path) if gt_path is not None else None
        if gt_topic is not None and isinstance(source, RosbagSource):
            gt = source.read_groundtruth(gt_topic)
            gt_path = Path(f"{source.path}:{gt_topic}")
        noise_path = Path(imu_calib) if imu_calib is not None else find_imu_noise(mav0, calib_path)
        noise = read_imu_noise(noise_path) if noise_path is not None else None
        return Sequence(
            source,
            calibration,
            resize=resize,
            groundtruth=gt,
            groundtruth_path=gt_path,
            imu_noise=noise,
            max_imu_gap_s=max_imu_gap_s,
            start=start,
            stop=stop,
        )
    except BaseException:
        source.close()
        raise
