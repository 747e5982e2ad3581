"""Readers for the ASL CSV files (IMU, ground truth) and TUM trajectories, with clear errors."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import yaml

from avio.data.imu_repair import drop_bad_rows, drop_spikes
from avio.data.types import GroundTruth, ImuNoise, ImuSamples
from avio.errors import CalibrationError, ConfigError, DataError, GroundTruthError, TimestampError
from avio.geometry.so3_np import quat_wxyz_to_matrix


def _load_csv(
    path: Path, min_cols: int, error: type[DataError] = DataError, finite: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Numeric rows of an ASL CSV (``#`` header skipped); timestamps kept exact as int64.

    With ``finite`` a NaN or infinite value is an error; without, the caller repairs them.
    """
    if not path.is_file():
        raise error(path, "file not found")
    try:
        rows = []
        with path.open("r") as fh:
            for lineno, line in enumerate(fh, 1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                parts = line.replace(" ", "").split(",")
                if len(parts) < min_cols:
                    raise error(
                        path, f"line {lineno}: expected {min_cols} columns, got {len(parts)}"
                    )
                rows.append(parts)
    except UnicodeDecodeError as exc:
        raise error(path, f"not a text CSV file ({exc.reason})") from None
    except OSError as exc:
        raise error(path, f"unreadable ({exc.strerror or exc})") from None
    if not rows:
        raise error(path, "no data rows")
    ncol = len(rows[0])
    if any(len(r) != ncol for r in rows):
        raise error(path, "rows have different numbers of columns")
    try:
        t = np.array([int(r[0]) for r in rows], dtype=np.int64)
        vals = np.array([[float(x) for x in r[1:]] for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise error(path, f"non-numeric value ({exc})") from None
    except OverflowError:
        raise error(path, "timestamp out of the int64 range") from None
    if finite and not np.all(np.isfinite(vals)):
        raise error(path, "contains NaN or infinite values")
    return t, vals


def _check_increasing(path: Path, t_ns: np.ndarray) -> None:
    bad = np.nonzero(np.diff(t_ns) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise TimestampError(
            path, f"timestamps not increasing at row {i + 2}: {t_ns[i]} then {t_ns[i + 1]}"
        )


def read_imu_csv(path: str | Path) -> ImuSamples:
    """ASL ``imu0/data.csv``: ``timestamp [ns], w_x, w_y, w_z, a_x, a_y, a_z``.

    NaN samples, repeated timestamps and spikes are dropped with a warning
    (``avio.data.imu_repair``); timestamps that go backwards are a TimestampError.
    """
    path = Path(path)
    t, vals = _load_csv(path, 7, finite=False)
    if vals.shape[1] < 6:
        raise DataError(path, f"expected 7 columns, got {vals.shape[1] + 1}")
    t, vals = drop_bad_rows(path, t, vals)
    imu = ImuSamples(t, np.ascontiguousarray(vals[:, 0:3]), np.ascontiguousarray(vals[:, 3:6]))
    return drop_spikes(path, imu)


def read_groundtruth(path: str | Path) -> GroundTruth:
    """Ground truth: ASL CSV with 17 (pose, velocity, biases) or 8 (pose) columns, or TUM text.

    ASL quaternions are w, x, y, z; TUM lines are ``t tx ty tz qx qy qz qw`` with t in seconds.
    """
    path = Path(path)
    if not path.is_file():
        raise GroundTruthError(path, "file not found")
    if path.suffix.lower() in (".txt", ".tum"):
        return _read_tum(path)
    t, vals = _load_csv(path, 8, GroundTruthError)
    if vals.shape[1] not in (7, 16):
        raise GroundTruthError(path, f"expected 8 or 17 columns, got {vals.shape[1] + 1}")
    _check_increasing(path, t)
    p = vals[:, 0:3]
    R = quat_wxyz_to_matrix(vals[:, 3:7])
    if vals.shape[1] == 16:
        v, bg, ba = vals[:, 7:10].copy(), vals[:, 10:13].copy(), vals[:, 13:16].copy()
        return GroundTruth(t, p, R, v, bg, ba)
    return GroundTruth(t, p, R)


def _read_tum(path: Path) -> GroundTruth:
    try:
        with warnings.catch_warnings():  # an empty file is our error below, not a UserWarning
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError as exc:
        raise GroundTruthError(path, f"malformed TUM trajectory ({exc})") from None
    if data.shape[0] == 0 or data.shape[1] != 8:
        raise GroundTruthError(path, f"TUM trajectory needs 8 columns, got {data.shape[1]}")
    t = np.round(data[:, 0] * 1e9).astype(np.int64)
    _check_increasing(path, t)
    q_wxyz = np.concatenate([data[:, 7:8], data[:, 4:7]], axis=1)
    return GroundTruth(t, data[:, 1:4].copy(), quat_wxyz_to_matrix(q_wxyz))


def read_yaml(path: str | Path, error: type[DataError] = CalibrationError) -> dict:
    """A YAML mapping (OpenCV's ``%YAML:1.0`` header tolerated), or a clear error."""
    path = Path(path)
    if not path.is_file():
        raise error(path, "file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(path, f"not a text YAML file ({exc.reason})") from None
    except OSError as exc:
        raise error(path, f"unreadable ({exc.strerror or exc})") from None
    if text.startswith("%YAML"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(path, f"malformed YAML ({exc})") from None
    except (ValueError, OverflowError, RecursionError) as exc:  # PyYAML's constructors
        raise error(path, f"malformed YAML ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise error(path, "expected a YAML mapping")
    return data


def read_imu_noise(path: str | Path) -> ImuNoise:
    """Noise densities and random walks from an ASL ``imu0/sensor.yaml``."""
    data = read_yaml(path)
    keys = (
        "gyroscope_noise_density", "gyroscope_random_walk",
        "accelerometer_noise_density", "accelerometer_random_walk",
    )
    missing = [k for k in keys if k not in data]
    if missing:
        raise CalibrationError(path, f"missing keys {missing}")
    try:
        vals = [float(data[k]) for k in keys]
        rate = float(data.get("rate_hz", 200.0))
    except (TypeError, ValueError, OverflowError) as exc:
        raise CalibrationError(path, f"non-numeric noise parameter ({exc})") from None
    try:
        return ImuNoise(gyro_noise_density=vals[0], gyro_random_walk=vals[1],
                        acc_noise_density=vals[2], acc_random_walk=vals[3], rate_hz=rate)
    except ConfigError as exc:  # a bad value in the file: name the file
        raise CalibrationError(path, str(exc)) from None
