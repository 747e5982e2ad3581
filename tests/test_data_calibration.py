"""Calibration parsing: EuRoC sensor.yaml, Kalibr camchain (T_cam_imu inverted), bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.asl import IMU_YAML, T_BS, sensor_yaml
from scipy.spatial.transform import Rotation

from avio.data.calibration import (
    read_camera_calibration,
    read_euroc_camera,
    read_kalibr_camchain,
)
from avio.data.csv_io import read_imu_noise
from avio.data.types import ImuNoise
from avio.errors import CalibrationError, ConfigError

TUMVI_INTR = [190.97847715128717, 190.9733070521226, 254.93170605935475, 256.8974428996504]
TUMVI_DIST = [0.0034823894022493434, 0.0007150348452162257, -0.0020532361418706202,
              0.00020293673591811182]  # fmt: skip


def camchain_yaml(T_cam_imu: np.ndarray, model: str | None = "equidistant") -> str:
    rows = "\n".join(f"  - {list(map(float, r))}" for r in T_cam_imu)
    model_line = "" if model is None else f"  distortion_model: {model}\n"
    return (
        "cam0:\n"
        f"  T_cam_imu:\n{rows}\n"
        "  cam_overlaps: [1]\n  camera_model: pinhole\n"
        f"  distortion_coeffs: {TUMVI_DIST}\n{model_line}"
        f"  intrinsics: {TUMVI_INTR}\n  resolution: [512, 512]\n  rostopic: /cam0/image_raw\n"
    )


def random_rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 0.1
    return T


def test_euroc_sensor_yaml(tmp_path: Path) -> None:
    p = tmp_path / "sensor.yaml"
    p.write_text(
        sensor_yaml(
            752,
            480,
            [458.654, 457.296, 367.215, 248.375],
            [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
        )
    )
    c = read_euroc_camera(p)
    assert (c.width, c.height) == (752, 480)
    assert c.distortion_model == "radtan" and c.camera_model == "pinhole-radtan"
    np.testing.assert_array_equal(c.T_bc.reshape(-1), T_BS)
    np.testing.assert_allclose(c.K, [[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
    assert c.rate_hz == 20 and c.has_distortion and c.source == p
    auto = read_camera_calibration(p)
    assert auto.camera_model == c.camera_model
    np.testing.assert_array_equal(auto.K, c.K)
    np.testing.assert_array_equal(auto.distortion, c.distortion)


def test_real_euroc_calibration(mh01: Path) -> None:
    c = read_camera_calibration(mh01 / "mav0" / "cam0" / "sensor.yaml")
    assert c.fx == pytest.approx(458.654) and c.distortion[0] == pytest.approx(-0.28340811)
    # T_BS of EuRoC cam0: camera x axis is the body's -y axis (to 1e-3)
    np.testing.assert_allclose(c.T_bc[:3, 0], [0.0149, 0.9996, -0.0258], atol=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kalibr_camchain_inverts_T_cam_imu(tmp_path: Path, seed: int) -> None:
    T_cb = random_rigid(seed)
    p = tmp_path / "camchain.yaml"
    p.write_text(camchain_yaml(T_cb))
    c = read_kalibr_camchain(p)
    np.testing.assert_allclose(c.T_bc @ T_cb, np.eye(4), atol=1e-12)
    assert c.distortion_model == "equidistant" and (c.width, c.height) == (512, 512)
    np.testing.assert_allclose(c.distortion, TUMVI_DIST)
    assert read_camera_calibration(p).camera_model == "pinhole-equidistant"


def test_camera_model_flag(tmp_path: Path) -> None:
    p = tmp_path / "camchain.yaml"
    p.write_text(camchain_yaml(np.eye(4), model=None))
    with pytest.raises(CalibrationError, match="camera_model"):
        read_camera_calibration(p)
    assert read_camera_calibration(p, camera_model="equidistant").distortion_model == "equidistant"
    assert read_camera_calibration(p, camera_model="radtan").distortion_model == "radtan"
    with pytest.raises(CalibrationError, match="unsupported distortion model"):
        read_camera_calibration(p, camera_model="omni")


GOOD = sensor_yaml(64, 48, [50.0, 50.0, 32.0, 24.0], [0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            GOOD.replace("intrinsics: [50.0, 50.0, 32.0, 24.0]", "intrinsics: [50.0, 50.0, 32.0]"),
            "intrinsics needs 4",
        ),
        (
            GOOD.replace("intrinsics: [50.0, 50.0, 32.0, 24.0]", "intrinsics: [a, b, c, d]"),
            "not numeric",
        ),
        (
            GOOD.replace("intrinsics: [50.0, 50.0, 32.0, 24.0]", "intrinsics: [-5, 50, 32, 24]"),
            "focal lengths",
        ),
        (GOOD.replace("resolution: [64, 48]", "resolution: [64.5, 48]"), "resolution"),
        (
            GOOD.replace("distortion_model: radial-tangential", "distortion_model: omni"),
            "unsupported distortion model",
        ),
        (GOOD.replace("camera_model: pinhole", "camera_model: ds"), "unsupported camera model"),
        (GOOD.replace("0.0148655429818", "0.5"), "not orthonormal"),
        ("\n".join(ln for ln in GOOD.splitlines() if "intrinsics" not in ln), "neither|missing"),
        (GOOD + "  bad: [unclosed\n", "malformed YAML"),
        ("- just\n- a list\n", "mapping"),
    ],
)
def test_malformed_calibration_names_file_and_problem(
    tmp_path: Path, text: str, message: str
) -> None:
    p = tmp_path / "sensor.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError, match=message) as info:
        read_camera_calibration(p)
    assert info.value.path == p


def test_missing_calibration(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="not found"):
        read_camera_calibration(tmp_path / "nope.yaml")


def test_camchain_without_cam0_entry(tmp_path: Path) -> None:
    p = tmp_path / "camchain.yaml"
    p.write_text(camchain_yaml(np.eye(4)).replace("cam0:", "cam1:"))
    with pytest.raises(CalibrationError, match="cam0"):
        read_kalibr_camchain(p)


def test_imu_noise_is_keyword_only_with_euroc_like_defaults() -> None:
    with pytest.raises(TypeError):
        ImuNoise(1.6968e-04, 1.9393e-05, 2.0e-3, 3.0e-3)  # type: ignore[misc]
    n = ImuNoise()
    assert (n.acc_noise_density, n.gyro_noise_density, n.acc_random_walk,
            n.gyro_random_walk) == (2.0e-3, 1.7e-4, 3.0e-3, 1.9e-5)
    assert (n.integration_sigma, n.gravity, n.rate_hz) == (1e-4, 9.81, 200.0)
    g = ImuNoise(gravity=9.79).gravity_vector
    assert g.dtype == np.float64 and g.shape == (3,)
    np.testing.assert_array_equal(g, [0.0, 0.0, -9.79])


@pytest.mark.parametrize("name", ["acc_noise_density", "gyro_noise_density", "acc_random_walk",
                                  "gyro_random_walk", "integration_sigma", "gravity", "rate_hz"])
@pytest.mark.parametrize("value", [-1e-3, float("nan"), float("inf"), "abc"])
def test_imu_noise_rejects_bad_values(name: str, value: object) -> None:
    with pytest.raises(ConfigError, match=name):
        ImuNoise(**{name: value})


def test_imu_noise_zero_only_where_it_means_something() -> None:
    assert ImuNoise(integration_sigma=0.0).integration_sigma == 0.0
    for name in ("acc_noise_density", "gyro_noise_density", "gravity", "rate_hz"):
        with pytest.raises(ConfigError, match=name):
            ImuNoise(**{name: 0.0})


def test_read_imu_noise_maps_gyro_and_acc_keys(tmp_path: Path) -> None:
    p = tmp_path / "sensor.yaml"
    p.write_text(IMU_YAML)
    n = read_imu_noise(p)
    assert (n.gyro_noise_density, n.gyro_random_walk) == (1.6968e-04, 1.9393e-05)
    assert (n.acc_noise_density, n.acc_random_walk, n.rate_hz) == (2.0e-3, 3.0e-3, 200.0)


@pytest.mark.parametrize("key, value", [
    ("accelerometer_noise_density", "-2.0e-3"), ("gyroscope_random_walk", ".nan"),
    ("gyroscope_noise_density", "0.0"), ("rate_hz", "-200"),
])
def test_read_imu_noise_bad_value_names_the_file(tmp_path: Path, key: str, value: str) -> None:
    p = tmp_path / "imu0" / "sensor.yaml"
    p.parent.mkdir()
    lines = [ln for ln in IMU_YAML.splitlines() if not ln.startswith(f"{key}:")]
    p.write_text("\n".join(lines + [f"{key}: {value}"]) + "\n")
    with pytest.raises(CalibrationError) as info:
        read_imu_noise(p)
    assert info.value.path == p
    assert str(p) in str(info.value)
