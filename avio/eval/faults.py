"""Fault injection: copies of an ASL sequence with one fault each, for the fault matrix.

:func:`copy_sequence` hard-links (or copies) a sequence folder, optionally cut to its first
frames; :func:`inject` then breaks the copy in one way (:data:`FAULTS`) and says what a run on
it must show: a clear error naming a file, a recovered run or a degraded one. Files of the copy
are never written in place (:func:`_write`), so a hard-linked original is never touched.
``scripts/fault_matrix.py`` runs the system on every copy (docs/faults.md).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from avio.data.sequence import asl_mav0
from avio.errors import ConfigError, DataError

CLEAR_ERROR, RECOVERED, DEGRADED = "clear error", "recovered", "degraded"
#: The ADIS16448's full scale (1000 deg/s, 18 g): what a glitching sample reads.
SPIKE_GYRO_RAD_S, SPIKE_ACC_M_S2 = 17.45, 176.5


@dataclass(frozen=True)
class Injected:
    """A faulted copy: what to run (``data`` and ``args`` for run_sequence) and, for a clear
    error, the file its message must name (``culprit``)."""

    data: Path
    culprit: Path | None = None
    args: list[str] = field(default_factory=list)
    note: str = ""


@dataclass(frozen=True)
class Fault:
    """One fault: its name, what a run on it must show, and how to inject it."""

    name: str
    expected: str
    inject: Callable[[Path, int], Injected]  # (copy root, frame index to break) -> Injected
    what: str
    quick: bool = False  # part of the reduced matrix (the test suite's)


class NotFeasibleError(DataError):
    """This fault cannot be injected into this sequence (e.g. no still start)."""


# --------------------------------------------------------------------------- file helpers


def _write(path: Path, data: bytes | str) -> None:
    """Replace ``path`` by a new file (never write through a hard link to the original)."""
    path.unlink(missing_ok=True)
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_bytes(data)


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _split_csv(path: Path) -> tuple[list[str], list[str]]:
    """(comment lines, data lines) of an ASL CSV."""
    lines = path.read_text().splitlines()
    head = [ln for ln in lines if ln.startswith("#")]
    return head, [ln for ln in lines if ln.strip() and not ln.startswith("#")]


def _write_csv(path: Path, head: list[str], rows: list[str]) -> None:
    _write(path, "".join(ln + "\n" for ln in [*head, *rows]))


def _stamp(row: str) -> int:
    return int(row.split(",")[0])


def copy_sequence(src: str | Path, dst: str | Path, max_frames: int | None = None) -> Path:
    """Copy the ASL folder ``src`` to ``dst`` (hard links where possible), keeping only the
    first ``max_frames`` camera (and depth) frames; returns ``dst``."""
    src, dst = Path(src), Path(dst)
    if dst.exists():
        shutil.rmtree(dst)
    mav0 = asl_mav0(src)
    shutil.copytree(mav0.parent if mav0 != src else src, dst, copy_function=_link_or_copy,
                    ignore=shutil.ignore_patterns("data"))
    out = asl_mav0(dst)
    for stream in sorted(p for p in mav0.iterdir() if p.is_dir()):
        _copy_stream(stream, out / stream.name, max_frames if stream.name in ("cam0", "depth0")
                     else None)
    return dst


def _copy_stream(stream: Path, out: Path, max_frames: int | None) -> None:
    """One ``mav0/<stream>``: its data.csv (cut to ``max_frames`` rows) and data/ files."""
    if not (stream / "data").is_dir():
        return
    (out / "data").mkdir(parents=True, exist_ok=True)
    csv = stream / "data.csv"
    names = None
    if csv.is_file():
        head, rows = _split_csv(csv)
        rows = rows[:max_frames] if max_frames else rows
        _write_csv(out / "data.csv", head, rows)
        names = [r.split(",")[1].strip() for r in rows if "," in r]
    for name in names if names is not None else os.listdir(stream / "data"):
        if (stream / "data" / name).is_file():
            _link_or_copy(stream / "data" / name, out / "data" / name)


# --------------------------------------------------------------------------- image faults


def _cam(root: Path) -> Path:
    return asl_mav0(root) / "cam0"


def _image_path(root: Path, k: int) -> Path:
    _, rows = _split_csv(_cam(root) / "data.csv")
    return _cam(root) / "data" / rows[k].split(",")[1].strip()


def _missing_image(root: Path, k: int) -> Injected:
    path = _image_path(root, k)
    path.unlink()
    return Injected(root, path)


def _truncated_image(root: Path, k: int) -> Injected:
    path = _image_path(root, k)
    data = path.read_bytes()
    _write(path, data[: len(data) // 2])
    return Injected(root, path)


def _corrupt_image(root: Path, k: int) -> Injected:
    path = _image_path(root, k)
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(k)
    mid = len(data) // 2
    data[mid : mid + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    _write(path, bytes(data))
    return Injected(root, path)


def _dropped_frame(root: Path, k: int) -> Injected:
    csv = _cam(root) / "data.csv"
    head, rows = _split_csv(csv)
    path = _image_path(root, k)
    path.unlink()
    _write_csv(csv, head, rows[:k] + rows[k + 1 :])
    return Injected(root, csv)


def _duplicated_timestamp(root: Path, k: int) -> Injected:
    csv = _cam(root) / "data.csv"
    head, rows = _split_csv(csv)
    rows[k + 1] = f"{_stamp(rows[k])},{rows[k + 1].split(',', 1)[1]}"
    _write_csv(csv, head, rows)
    return Injected(root, csv)


def _out_of_order(root: Path, k: int) -> Injected:
    csv = _cam(root) / "data.csv"
    head, rows = _split_csv(csv)
    rows[k], rows[k + 1] = rows[k + 1], rows[k]
    _write_csv(csv, head, rows)
    return Injected(root, csv)


def _edit_images(root: Path, k: int, n: int, edit: Callable[[np.ndarray], np.ndarray]
                 ) -> Injected:
    """Replace frames k .. k+n-1 (those that exist) by ``edit(image)``, as new PNG files."""
    n = min(n, len(_split_csv(_cam(root) / "data.csv")[1]) - k)
    for j in range(k, k + n):
        path = _image_path(root, j)
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        ok, buf = cv2.imencode(".png", edit(image))
        if not ok:
            raise DataError(path, "could not re-encode the edited image")
        _write(path, buf.tobytes())
    return Injected(root, note=f"{n} frames")


def _black(root: Path, k: int) -> Injected:
    return _edit_images(root, k, 3, np.zeros_like)


def _saturated(root: Path, k: int) -> Injected:
    return _edit_images(root, k, 3, lambda im: np.full_like(im, 255))


def _motion_blur(root: Path, k: int) -> Injected:
    kernel = np.full((1, 25), 1.0 / 25, np.float32)  # a 25-pixel horizontal smear
    return _edit_images(root, k, 5, lambda im: cv2.filter2D(im, -1, kernel))


def _no_texture(root: Path, k: int) -> Injected:
    def flat(im: np.ndarray) -> np.ndarray:  # only the shading below 1/32 of the image size
        h, w = im.shape[:2]
        small = cv2.resize(im, (max(w // 32, 1), max(h // 32, 1)), interpolation=cv2.INTER_AREA)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return _edit_images(root, k, 20, flat)


# --------------------------------------------------------------------------- IMU faults


def _imu_csv(root: Path) -> Path:
    return asl_mav0(root) / "imu0" / "data.csv"


def _frame_time(root: Path, k: int) -> int:
    _, rows = _split_csv(_cam(root) / "data.csv")
    return _stamp(rows[k])


def _imu_gap(seconds: float) -> Callable[[Path, int], Injected]:
    def inject(root: Path, k: int) -> Injected:
        csv = _imu_csv(root)
        head, rows = _split_csv(csv)
        _, frames = _split_csv(_cam(root) / "data.csv")
        length = int(seconds * 1e9)  # the gap lies between frames, moved earlier to fit
        latest = _stamp(frames[-1]) - length - 50_000_000
        t0 = max(_stamp(frames[0]), min(_stamp(frames[k]), latest))
        t1 = t0 + length
        _write_csv(csv, head, [r for r in rows if not t0 < _stamp(r) < t1])
        return Injected(root, csv, note=f"{seconds:g} s")
    return inject


def _imu_rows_after(root: Path, k: int) -> tuple[Path, list[str], list[str], int]:
    csv = _imu_csv(root)
    head, rows = _split_csv(csv)
    t0 = _frame_time(root, k)
    return csv, head, rows, next(i for i, r in enumerate(rows) if _stamp(r) > t0)


def _imu_spikes(root: Path, k: int) -> Injected:
    csv, head, rows, i0 = _imu_rows_after(root, k)
    for n, i in enumerate(range(i0, i0 + 5 * 37, 37)):  # 5 single-sample glitches, 0.185 s apart
        parts = rows[i].split(",")
        if n % 2:
            parts[5] = f"{SPIKE_ACC_M_S2}"
        else:
            parts[1] = f"{SPIKE_GYRO_RAD_S}"
        rows[i] = ",".join(parts)
    _write_csv(csv, head, rows)
    return Injected(root, csv, note="5 samples at full scale")


def _imu_nan(root: Path, k: int) -> Injected:
    csv, head, rows, i0 = _imu_rows_after(root, k)
    for n, i in enumerate(range(i0, i0 + 10 * 13, 13)):  # 10 samples, every 65 ms
        parts = rows[i].split(",")
        parts[1 + n % 6] = "nan"
        rows[i] = ",".join(parts)
    _write_csv(csv, head, rows)
    return Injected(root, csv, note="10 samples")


def _clock_offset(root: Path, k: int) -> Injected:
    csv = _imu_csv(root)
    head, rows = _split_csv(csv)
    shift = 20_000_000  # the IMU clock 20 ms late against the camera's (and ground truth's)
    _write_csv(csv, head, [f"{_stamp(r) + shift},{r.split(',', 1)[1]}" for r in rows])
    return Injected(root, csv, note="IMU +20 ms")


# --------------------------------------------------------------------------- files and configs


def _calib(root: Path) -> Path:
    return _cam(root) / "sensor.yaml"


def _wrong_resolution(root: Path, k: int) -> Injected:
    path = _calib(root)
    text = path.read_text()
    if "\nresolution:" not in text:
        raise NotFeasibleError(path, "no resolution line")
    wrong = "resolution: [752, 480]" if "[640, 480]" in text else "resolution: [640, 480]"
    _write(path, "\n".join(wrong if ln.startswith("resolution:") else ln
                           for ln in text.splitlines()) + "\n")
    return Injected(root, path)


def _empty_imu_csv(root: Path, k: int) -> Injected:
    _write(_imu_csv(root), b"")
    return Injected(root, _imu_csv(root))


def _header_only_cam_csv(root: Path, k: int) -> Injected:
    csv = _cam(root) / "data.csv"
    head, _ = _split_csv(csv)
    _write_csv(csv, head, [])
    return Injected(root, csv)


def _bag_without_topics(root: Path, k: int) -> Injected:
    # Imported here: rosbags is only needed for this fault.
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    bag = root / "other_topics.bag"
    bag.unlink(missing_ok=True)
    with Writer(bag) as w:
        conn = w.add_connection("/camera/imu", "sensor_msgs/msg/Imu", typestore=ts)
        v3, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        for j in range(20):
            t = _frame_time(root, 0) + j * 5_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            msg = T["sensor_msgs/msg/Imu"](
                header=T["std_msgs/msg/Header"](seq=j, stamp=stamp, frame_id="imu"),
                orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=np.zeros(9),
                angular_velocity=v3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v3(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9))
            w.write(conn, t, ts.serialize_ros1(msg, "sensor_msgs/msg/Imu"))
    return Injected(bag, bag, args=["--calib", str(_calib(root))])


def _config(text: str) -> Callable[[Path, int], Injected]:
    def inject(root: Path, k: int) -> Injected:
        path = root / "bad_config.yaml"
        _write(path, text)
        return Injected(root, path, args=["--config", str(path)])
    return inject


def shipped_weights() -> Path:
    """The shipped front-end weights (read here as bytes and JSON, never loaded as a network)."""
    return Path(__file__).resolve().parents[1] / "weights" / "frontend_cpu.safetensors"


def _weights_other_preset(root: Path, k: int) -> Injected:
    """The shipped tensors under metadata of the ``paper`` preset (another network's sizes)."""
    src = shipped_weights().read_bytes()
    n = int.from_bytes(src[:8], "little")
    header = json.loads(src[8 : 8 + n])
    meta = json.loads(header["__metadata__"]["avio"])
    meta["config"].update(name="paper", input_width=752, input_height=480, encoder_width=32,
                          match_dim=128, context_dim=384, update_dim=384, patches_per_frame=96,
                          max_edges=9600)
    header["__metadata__"]["avio"] = json.dumps(meta, sort_keys=True)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    path = root / "frontend_paper.safetensors"
    _write(path, len(text).to_bytes(8, "little") + text + src[8 + n :])
    return Injected(root, path, args=["--frontend", "learned", "--weights", str(path)])


def _weights_corrupt(root: Path, k: int) -> Injected:
    data = shipped_weights().read_bytes()
    path = root / "frontend_corrupt.safetensors"
    _write(path, data[: len(data) // 2])  # cut off mid-way, as an interrupted download
    return Injected(root, path, args=["--frontend", "learned", "--weights", str(path)])


# --------------------------------------------------------------------------- standing still


def _standing_still(root: Path, k: int) -> Injected:
    """3 s more at rest before the motion starts: the first frame repeated, the IMU of the still
    start repeated, ground truth held, everything after shifted by 3 s (needs a still start)."""
    mav0 = asl_mav0(root)
    pause = 3_000_000_000
    t_cam0 = _frame_time(root, 0)
    _check_still_start(mav0, t_cam0)
    for stream in ("cam0", "depth0"):
        if (mav0 / stream / "data.csv").is_file():
            _pause_frames(mav0 / stream, t_cam0, pause)
    _pause_samples(mav0 / "imu0" / "data.csv", t_cam0, pause, repeat=True)
    gt = mav0 / "state_groundtruth_estimate0" / "data.csv"
    if gt.is_file():
        _pause_samples(gt, t_cam0, pause, repeat=False)
    return Injected(root, note="3 s")


def _check_still_start(mav0: Path, t_cam0: int) -> None:
    gt = mav0 / "state_groundtruth_estimate0" / "data.csv"
    if not gt.is_file():
        raise NotFeasibleError(gt, "no ground truth to tell a still start")
    _, rows = _split_csv(gt)
    first = [np.array(r.split(",")[1:4], float) for r in rows if _stamp(r) <= t_cam0 + 500_000_000]
    if len(first) < 2 or np.ptp(np.array(first), axis=0).max() > 1e-4:
        raise NotFeasibleError(gt, "the sequence does not start at rest")


def _pause_frames(stream: Path, t_split: int, pause: int) -> None:
    """Frames of ``stream`` at or after ``t_split`` shifted by ``pause``; the gap filled with
    copies of the first frame at the stream's rate."""
    csv = stream / "data.csv"
    head, rows = _split_csv(csv)
    dt = _stamp(rows[1]) - _stamp(rows[0])
    first = rows[0].split(",")[1].strip()
    ext = Path(first).suffix
    new = []
    for j in range(pause // dt):
        name = f"still_{j:04d}{ext}"
        _link_or_copy(stream / "data" / first, stream / "data" / name)
        new.append(f"{t_split + j * dt},{name}")
    shifted = [f"{_stamp(r) + pause},{r.split(',', 1)[1]}" for r in rows if _stamp(r) >= t_split]
    _write_csv(csv, head, [r for r in rows if _stamp(r) < t_split] + new + shifted)


def _pause_samples(csv: Path, t_split: int, pause: int, repeat: bool) -> None:
    """Rows at or after ``t_split`` shifted by ``pause``; the gap filled with the rows before
    ``t_split`` repeated (``repeat``: still IMU readings) or the last one held (poses)."""
    head, rows = _split_csv(csv)
    before = [r for r in rows if _stamp(r) < t_split]
    after = [r for r in rows if _stamp(r) >= t_split]
    dt = _stamp(rows[1]) - _stamp(rows[0])
    still = [r for r in rows if _stamp(r) < t_split + 500_000_000]  # at rest (checked)
    src = still if repeat else [after[0]]
    fill = [f"{t_split + j * dt},{src[j % len(src)].split(',', 1)[1]}" for j in range(pause // dt)]
    _write_csv(csv, head, before + fill + [f"{_stamp(r) + pause},{r.split(',', 1)[1]}"
                                            for r in after])


# --------------------------------------------------------------------------- fast rotation

#: The sudden fast rotation: a 90 deg yaw (a pan of the camera) in 0.5 s, a quintic
#: smoothstep peaking at 1.875 x 90 deg / 0.5 s = 337.5 deg/s (5.9 rad/s, a third of the
#: ADIS16448's full scale), about 130 px of image motion per frame at 752x480.
BURST_DEG, BURST_S = 90.0, 0.5


def _rotation_burst(root: Path, k: int) -> Injected:
    """Re-render the copy (preset, seed, length and knobs of its ``synthetic.yaml``, only its
    frames) with a yaw burst starting at frame ``k`` (moved earlier to end 0.25 s before the
    last frame). Needs a synthetic sequence; the frames before the burst come out unchanged
    (checked against the copy's ground truth)."""
    # Imported here: the renderer (scipy, scikit-image) loads only for this fault.
    from avio.data.synthetic import generate_sequence

    mav0 = asl_mav0(root)
    spec_path = mav0 / "synthetic.yaml"
    if not spec_path.is_file():
        raise NotFeasibleError(spec_path, "not a synthetic sequence (no synthetic.yaml to "
                               "re-render it from)")
    spec = yaml.safe_load(spec_path.read_text())
    _, frames = _split_csv(_cam(root) / "data.csv")
    gt = mav0 / "state_groundtruth_estimate0" / "data.csv"
    _, gt_rows = _split_csv(gt)
    t_imu0 = _stamp(_split_csv(_imu_csv(root))[1][0])
    t_first, t_k, t_last = ((_stamp(frames[i]) - t_imu0) * 1e-9 for i in (0, k, -1))
    t0 = max(t_first, min(t_k, t_last - BURST_S - 0.25))
    if t0 + BURST_S + 0.25 > t_last:
        raise NotFeasibleError(_cam(root) / "data.csv", "too few frames for the burst")
    knobs = {**spec["knobs"], "rotation_burst_deg": BURST_DEG, "rotation_burst_s": BURST_S,
             "rotation_burst_at_s": round(t0, 3)}
    tmp = root.parent / f".{root.name}.burst"
    try:
        try:
            generate_sequence(tmp, spec["preset"], spec["seconds"], spec["seed"],
                              overwrite=True, progress=False, frames=len(frames), **knobs)
        except ConfigError as exc:  # e.g. knobs of another generator version
            raise NotFeasibleError(spec_path, f"cannot re-render it: {exc}") from None
        _, new_gt = _split_csv(asl_mav0(tmp) / "state_groundtruth_estimate0" / "data.csv")
        t_burst = t_imu0 + int(round(t0 * 1e9))
        before = [r for r in gt_rows if _stamp(r) < t_burst]
        if new_gt[: len(before)] != before:
            raise NotFeasibleError(gt, "re-rendering from synthetic.yaml does not reproduce "
                                   "the sequence (rendered by another generator version?)")
        shutil.rmtree(mav0)  # unlinks the hard links: the original is untouched
        os.replace(asl_mav0(tmp), mav0)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Injected(root, note=f"{BURST_DEG:g} deg in {BURST_S:g} s at t={t0:.2f} s")


# --------------------------------------------------------------------------- the list

FAULTS: tuple[Fault, ...] = (
    Fault("missing image", RECOVERED, _missing_image, "one image file deleted", quick=True),
    Fault("truncated image", RECOVERED, _truncated_image, "one PNG cut to half its bytes"),
    Fault("corrupt image", RECOVERED, _corrupt_image, "64 random bytes inside one PNG"),
    Fault("dropped frame", RECOVERED, _dropped_frame, "one frame's row and file removed"),
    Fault("duplicated timestamp", RECOVERED, _duplicated_timestamp,
          "a frame stamped with the previous frame's time"),
    Fault("out-of-order timestamps", CLEAR_ERROR, _out_of_order, "two frame rows swapped"),
    Fault("IMU gap 0.1 s", RECOVERED, _imu_gap(0.1), "IMU samples removed for 0.1 s"),
    Fault("IMU gap 2 s", CLEAR_ERROR, _imu_gap(2.0), "IMU samples removed for 2 s", quick=True),
    Fault("IMU spikes", RECOVERED, _imu_spikes, "5 single samples at the sensor's full scale"),
    Fault("IMU NaN", RECOVERED, _imu_nan, "10 samples with one NaN value", quick=True),
    Fault("camera-IMU clock offset", DEGRADED, _clock_offset,
          "IMU timestamps 20 ms late (no time-offset estimation yet)"),
    Fault("black images", DEGRADED, _black, "3 frames all black"),
    Fault("saturated images", DEGRADED, _saturated, "3 frames all white"),
    Fault("motion-blurred images", DEGRADED, _motion_blur, "5 frames smeared over 25 px"),
    Fault("no-texture stretch", DEGRADED, _no_texture, "20 frames (1 s) blurred flat"),
    Fault("standing still", RECOVERED, _standing_still, "3 s more at rest before the motion"),
    Fault("sudden fast rotation", DEGRADED, _rotation_burst,
          "synthetic only: re-rendered with a 90 deg yaw in 0.5 s (peak 5.9 rad/s)"),
    Fault("calibration of another resolution", CLEAR_ERROR, _wrong_resolution,
          "cam0/sensor.yaml says 640x480", quick=True),
    Fault("empty CSV", CLEAR_ERROR, _empty_imu_csv, "imu0/data.csv of 0 bytes"),
    Fault("header-only CSV", CLEAR_ERROR, _header_only_cam_csv, "cam0/data.csv with no row"),
    Fault("ROS bag without the topics", CLEAR_ERROR, _bag_without_topics,
          "a bag with only /camera/imu"),
    Fault("config: unknown key", CLEAR_ERROR, _config("tracking:\n  patchs_per_frame: 48\n"),
          "--config with a misspelt key", quick=True),
    Fault("config: wrong type", CLEAR_ERROR, _config("tracking:\n  patches_per_frame: many\n"),
          "--config with text for an int"),
    Fault("config: out of range", CLEAR_ERROR, _config("tracking:\n  window: -3\n"),
          "--config with a negative window"),
    Fault("weights of another preset", CLEAR_ERROR, _weights_other_preset,
          "--weights: paper-preset metadata over the cpu tensors"),
    Fault("corrupt weights", CLEAR_ERROR, _weights_corrupt,
          "--weights: the shipped file cut in half"),
)

#: Faults of issue 18 that the matrix leaves out, and why.
OMITTED: tuple[tuple[str, str], ...] = (
    ("learning: non-finite loss, exploding updates, kill -9 + --resume, disk full",
     "tested outside the matrix, in tests/test_learning_online.py: a non-finite or exploding "
     "loss is skipped and persistent ones roll the weights back; adapt.py killed with SIGKILL "
     "mid-epoch resumes from the last epoch's checkpoint; a checkpoint write that fails with "
     "ENOSPC keeps the old file"),
)


def fault(name: str) -> Fault:
    """The fault called ``name`` (ConfigError listing the names otherwise)."""
    for f in FAULTS:
        if f.name == name:
            return f
    raise ConfigError(f"unknown fault {name!r}; choose from {[f.name for f in FAULTS]}")


def inject(name: str, src: str | Path, dst: str | Path, at: int,
           max_frames: int | None = None) -> Injected:
    """Copy ``src`` to ``dst`` (first ``max_frames`` frames) and inject fault ``name`` at
    frame ``at`` of the copy."""
    root = copy_sequence(src, dst, max_frames)
    return fault(name).inject(root, at)
