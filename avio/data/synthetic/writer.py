"""Write a synthetic sequence in the EuRoC ASL layout (the same files the real datasets have)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from avio.data.types import ImuNoise, PinholeCamera
from avio.geometry.so3_np import matrix_to_quat_wxyz

IMU_HEADER = (
    "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
)
GT_HEADER = (
    "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
    "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
    "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
    "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
)


def _matrix_yaml(T: np.ndarray, indent: str = "  ") -> str:
    rows = [", ".join(f"{x:.12g}" for x in row) for row in T]
    body = (",\n" + indent + "       ").join(rows)
    return f"T_BS:\n{indent}cols: 4\n{indent}rows: 4\n{indent}data: [{body}]\n"


def write_cam_yaml(path: Path, T_bc: np.ndarray, cam: PinholeCamera, rate_hz: float) -> None:
    """cam0/sensor.yaml with EuRoC's keys; zero distortion (the renderer is an ideal pinhole)."""
    text = (
        "# General sensor definitions.\nsensor_type: camera\ncomment: avio synthetic cam0\n\n"
        "# Sensor extrinsics wrt. the body-frame.\n" + _matrix_yaml(T_bc) + "\n"
        "# Camera specific definitions.\n"
        f"rate_hz: {rate_hz:g}\nresolution: [{cam.width}, {cam.height}]\n"
        "camera_model: pinhole\n"
        f"intrinsics: [{cam.fx:.9g}, {cam.fy:.9g}, {cam.cx:.9g}, {cam.cy:.9g}] #fu, fv, cu, cv\n"
        "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
    )
    path.write_text(text)


def write_imu_yaml(path: Path, noise: ImuNoise) -> None:
    """imu0/sensor.yaml with EuRoC's noise keys (identity T_BS: the IMU is the body)."""
    text = (
        "sensor_type: imu\ncomment: avio synthetic imu0\n\n" + _matrix_yaml(np.eye(4)) +
        f"rate_hz: {noise.rate_hz:g}\n\n"
        f"gyroscope_noise_density: {noise.gyro_noise_density:.6e}     # [ rad / s / sqrt(Hz) ]\n"
        f"gyroscope_random_walk: {noise.gyro_random_walk:.6e}       # [ rad / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_noise_density: {noise.acc_noise_density:.6e}  # [ m / s^2 / sqrt(Hz) ]\n"
        f"accelerometer_random_walk: {noise.acc_random_walk:.6e}    # [ m / s^3 / sqrt(Hz) ]\n"
    )
    path.write_text(text)


def write_depth_yaml(path: Path, T_bc: np.ndarray, cam: PinholeCamera, rate_hz: float) -> None:
    """depth0/sensor.yaml: z-depth in the cam0 frame, 16-bit PNG in millimetres, 0 = invalid."""
    text = (
        "sensor_type: depth\ncomment: avio synthetic z-depth of cam0 (same pose and intrinsics)\n"
        + _matrix_yaml(T_bc) + f"rate_hz: {rate_hz:g}\nresolution: [{cam.width}, {cam.height}]\n"
        "depth_scale: 1000.0  # PNG value per metre; 0 = no surface\n"
    )
    path.write_text(text)


def write_frame_csv(path: Path, t_ns: np.ndarray) -> None:
    """``#timestamp [ns],filename`` with one ``<ts>.png`` per frame."""
    lines = ["#timestamp [ns],filename"] + [f"{t},{t}.png" for t in t_ns]
    path.write_text("\n".join(lines) + "\n")


def write_imu_csv(path: Path, t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> None:
    """imu0/data.csv at full precision."""
    lines = [IMU_HEADER]
    for t, g, a in zip(t_ns, gyro, acc, strict=True):
        lines.append(f"{t}," + ",".join(f"{x:.10g}" for x in (*g, *a)))
    path.write_text("\n".join(lines) + "\n")


def write_groundtruth_csv(
    path: Path, t_ns: np.ndarray, p: np.ndarray, R: np.ndarray, v: np.ndarray,
    bg: np.ndarray, ba: np.ndarray,
) -> None:
    """state_groundtruth_estimate0/data.csv: the 17 EuRoC columns."""
    q = matrix_to_quat_wxyz(R)
    lines = [GT_HEADER]
    for i, t in enumerate(t_ns):
        vals = (*p[i], *q[i], *v[i], *bg[i], *ba[i])
        lines.append(f"{t}," + ",".join(f"{x:.12g}" for x in vals))
    path.write_text("\n".join(lines) + "\n")


def write_png(path: Path, image: np.ndarray) -> None:
    """8- or 16-bit PNG (fast compression); raises if OpenCV cannot write it."""
    # Fast zlib level with the run-length strategy: quicker, and no larger, for these images.
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
              cv2.IMWRITE_PNG_STRATEGY_RLE]
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f"could not write {path}")


def depth_to_png(depth_m: np.ndarray) -> np.ndarray:
    """Metres (0 = invalid) to uint16 millimetres, saturating at 65.535 m."""
    mm = depth_m * np.float32(1000.0)
    mm += np.float32(0.5)  # depths are >= 0: round half up
    np.minimum(mm, np.float32(65535.0), out=mm)
    return mm.astype(np.uint16)


def write_config(path: Path, config: dict) -> None:
    """mav0/synthetic.yaml: everything needed to regenerate the sequence."""
    path.write_text(yaml.safe_dump(config, sort_keys=False))
