"""Camera calibration from EuRoC ``sensor.yaml`` or Kalibr ``camchain.yaml`` (cam0 only).

Both files are reduced to one :class:`CameraCalibration` record: the raw (distorted) pinhole
intrinsics, the distortion model and coefficients, the image size and the camera-to-body
extrinsic ``T_bc`` (EuRoC's ``T_BS`` as is; Kalibr's ``T_cam_imu`` inverted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avio.data.csv_io import read_yaml
from avio.data.types import PinholeCamera
from avio.errors import CalibrationError

#: Accepted spellings of the two supported distortion models, mapped to the canonical name.
DISTORTION_ALIASES: dict[str, str] = {
    "radtan": "radtan",
    "radial-tangential": "radtan",
    "radial_tangential": "radtan",
    "plumb_bob": "radtan",
    "equidistant": "equidistant",
    "equi": "equidistant",
    "fisheye": "equidistant",
}


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields explicitly
class CameraCalibration:
    """Raw cam0 calibration: pinhole intrinsics, 4 distortion coefficients, size and T_bc."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion_model: str  # "radtan" (k1 k2 p1 p2) or "equidistant" (k1 k2 k3 k4)
    distortion: np.ndarray  # (4,)
    T_bc: np.ndarray  # (4, 4) camera to body (IMU)
    rate_hz: float | None
    source: Path

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix of the raw (distorted) camera."""
        return self.pinhole.K

    @property
    def pinhole(self) -> PinholeCamera:
        """The raw intrinsics as a pinhole record (exact only when there is no distortion)."""
        return PinholeCamera(self.fx, self.fy, self.cx, self.cy, self.width, self.height)

    @property
    def camera_model(self) -> str:
        """Name of the raw model, e.g. ``pinhole-radtan`` or ``pinhole-equidistant``."""
        return f"pinhole-{self.distortion_model}"

    @property
    def has_distortion(self) -> bool:
        """False when every coefficient is exactly zero (undistortion is then the identity)."""
        return bool(np.any(self.distortion != 0.0))


def canonical_distortion_model(name: str, path: Path) -> str:
    """``radtan`` or ``equidistant`` for any accepted spelling; CalibrationError otherwise."""
    key = str(name).strip().lower()
    if key not in DISTORTION_ALIASES:
        raise CalibrationError(
            path, f"unsupported distortion model {name!r} (supported: radtan, equidistant)"
        )
    return DISTORTION_ALIASES[key]


def _floats(path: Path, name: str, value: object, n: int) -> np.ndarray:
    """``value`` as exactly ``n`` finite floats, or a CalibrationError naming the key."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(path, f"{name} is not numeric: {value!r}") from None
    if arr.size != n:
        raise CalibrationError(path, f"{name} needs {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(path, f"{name} contains NaN or infinite values")
    return arr


def _rigid(path: Path, name: str, T: np.ndarray) -> np.ndarray:
    """Check that ``T`` is a 4x4 rigid transform (orthonormal rotation, last row 0 0 0 1)."""
    R = T[:3, :3]
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise CalibrationError(path, f"{name} last row must be 0 0 0 1, got {T[3].tolist()}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise CalibrationError(path, f"{name} rotation is not orthonormal")
    return T


def _require(path: Path, data: dict, keys: tuple[str, ...]) -> None:
    missing = [k for k in keys if k not in data]
    if missing:
        raise CalibrationError(path, f"missing keys {missing}")


def _resolution(path: Path, value: object) -> tuple[int, int]:
    wh = _floats(path, "resolution", value, 2)
    if np.any(wh <= 0) or np.any(wh != np.round(wh)):
        raise CalibrationError(path, f"resolution must be two positive integers, got {value!r}")
    return int(wh[0]), int(wh[1])


def _build(
    path: Path,
    intr: object,
    dist_model: str,
    dist: object,
    res: object,
    T_bc: np.ndarray,
    rate: object,
) -> CameraCalibration:
    fx, fy, cx, cy = _floats(path, "intrinsics", intr, 4)
    if fx <= 0 or fy <= 0:
        raise CalibrationError(path, f"focal lengths must be positive, got {fx}, {fy}")
    w, h = _resolution(path, res)
    try:
        rate_hz = None if rate is None else float(rate)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(path, f"rate is not numeric: {rate!r}") from None
    return CameraCalibration(
        float(fx),
        float(fy),
        float(cx),
        float(cy),
        w,
        h,
        dist_model,
        _floats(path, "distortion coefficients", dist, 4),
        T_bc,
        rate_hz,
        path,
    )


def read_euroc_camera(path: str | Path, camera_model: str | None = None) -> CameraCalibration:
    """EuRoC ``mav0/cam0/sensor.yaml`` (pinhole, ``T_BS`` = T_bc)."""
    path = Path(path)
    data = read_yaml(path)
    _require(path, data, ("T_BS", "resolution", "intrinsics", "distortion_coefficients"))
    model = str(data.get("camera_model", "pinhole")).lower()
    if model != "pinhole":
        raise CalibrationError(path, f"unsupported camera model {model!r} (only pinhole)")
    dist_model = _distortion_name(path, data.get("distortion_model"), camera_model)
    tbs = data["T_BS"]
    raw = tbs.get("data") if isinstance(tbs, dict) else tbs
    T_bc = _rigid(path, "T_BS", _floats(path, "T_BS", raw, 16).reshape(4, 4))
    return _build(
        path,
        data["intrinsics"],
        dist_model,
        data["distortion_coefficients"],
        data["resolution"],
        T_bc,
        data.get("rate_hz"),
    )


def read_kalibr_camchain(
    path: str | Path, camera_model: str | None = None, camera: str = "cam0"
) -> CameraCalibration:
    """Kalibr ``camchain.yaml`` (``camera`` entry, ``T_cam_imu`` inverted to T_bc)."""
    path = Path(path)
    data = read_yaml(path)
    if camera not in data or not isinstance(data[camera], dict):
        raise CalibrationError(path, f"no {camera!r} entry (found {sorted(map(str, data))})")
    cam = data[camera]
    _require(path, cam, ("intrinsics", "distortion_coeffs", "resolution", "T_cam_imu"))
    model = str(cam.get("camera_model", "pinhole")).lower()
    if model != "pinhole":
        raise CalibrationError(path, f"unsupported camera model {model!r} (only pinhole)")
    dist_model = _distortion_name(path, cam.get("distortion_model"), camera_model)
    T_cb = _rigid(path, "T_cam_imu", _floats(path, "T_cam_imu", cam["T_cam_imu"], 16).reshape(4, 4))
    T_bc = np.eye(4)
    T_bc[:3, :3] = T_cb[:3, :3].T
    T_bc[:3, 3] = -T_cb[:3, :3].T @ T_cb[:3, 3]
    return _build(
        path,
        cam["intrinsics"],
        dist_model,
        cam["distortion_coeffs"],
        cam["resolution"],
        T_bc,
        cam.get("rate_hz"),
    )


def _distortion_name(path: Path, in_file: object, flag: str | None) -> str:
    """The model named by the ``camera_model`` flag if given, else by the file.

    The flag wins (it is the user's explicit statement, e.g. for files that omit the model);
    a file that names none and no flag is an error rather than a guess.
    """
    if flag is not None:
        return canonical_distortion_model(flag, path)
    if in_file is None:
        raise CalibrationError(
            path, "no distortion_model given: pass camera_model='radtan' or 'equidistant'"
        )
    return canonical_distortion_model(str(in_file), path)


def read_camera_calibration(path: str | Path, camera_model: str | None = None) -> CameraCalibration:
    """EuRoC ``sensor.yaml`` or Kalibr camchain, told apart by their keys (``cam0`` → Kalibr)."""
    path = Path(path)
    data = read_yaml(path)
    if "cam0" in data:
        return read_kalibr_camchain(path, camera_model)
    if "T_BS" in data or "intrinsics" in data:
        return read_euroc_camera(path, camera_model)
    raise CalibrationError(
        path, "neither a EuRoC sensor.yaml (T_BS, intrinsics) nor a Kalibr camchain (cam0)"
    )
