"""Static initialiser: synthetic checks, real EuRoC rest and motion (skipped without the data)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import EUROC_IMU_GT, EUROC_MH01, EUROC_V101_STATIC, require

from avio.data.csv_io import read_groundtruth, read_imu_csv
from avio.data.types import GroundTruth, ImuSamples
from avio.errors import ConfigError
from avio.geometry.so3_np import so3_exp
from avio.vio.static_init import (
    imu_stillness,
    is_still,
    rotation_from_up,
    static_initialize,
)

G = 9.81


def _tilt_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle between the gravity directions of two body attitudes (roll and pitch together)."""
    a, b = R1.T @ [0.0, 0.0, 1.0], R2.T @ [0.0, 0.0, 1.0]
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _roll_pitch_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(R[2, 0])])


def _still_imu(R_wb: np.ndarray, bg: np.ndarray, seconds: float = 1.5, seed: int = 0,
               vibration: float = 1.0) -> ImuSamples:
    """200 Hz at rest with ADIS-like white noise and rotor-like vibration (~1 m/s^2, 60-90 Hz)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 200) + 1
    t = np.arange(n) * 0.005
    f = R_wb.T @ np.array([0.0, 0.0, G])
    vib = vibration * np.stack([np.sin(2 * np.pi * (60 + 10 * i) * t + i) for i in range(3)], 1)
    acc = f + vib + rng.normal(0, 0.03, (n, 3))
    gyro = bg + 0.08 * vibration * vib[:, ::-1] + rng.normal(0, 2.4e-3, (n, 3))
    return ImuSamples((t * 1e9).round().astype(np.int64), gyro, acc)


def test_rotation_from_up_has_zero_yaw() -> None:
    rng = np.random.default_rng(1)
    for up in [*rng.normal(size=(20, 3)), np.array([9.1, 0.0, -3.4]), np.array([0, 0, -1.0])]:
        R = rotation_from_up(up)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R @ (up / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)
        assert abs(R[1, 0]) < 1e-12  # ZYX yaw atan2(R[1,0], R[0,0]) is zero


def test_synthetic_rest_with_vibration() -> None:
    R_true = so3_exp(np.array([0.2, -1.1, 0.7]))  # yaw is arbitrary: only the tilt is compared
    bg = np.array([-0.002, 0.02, 0.078])
    imu = _still_imu(R_true, bg)
    assert is_still(imu)
    s = static_initialize(imu)
    assert s is not None
    assert _tilt_deg(s.R_wb, R_true) < 0.1
    np.testing.assert_allclose(s.bias_gyro, bg, atol=1e-3)
    np.testing.assert_array_equal(s.bias_acc, np.zeros(3))
    np.testing.assert_array_equal(s.v_w, np.zeros(3))
    assert s.t_ns == imu.t_ns[200]  # the end of the 1 s window
    assert s.gravity_measured == pytest.approx(G, abs=0.05)


def test_raw_vibration_alone_would_count_as_motion() -> None:
    """The block means are what make rotor vibration pass: the raw std is about 1 m/s^2."""
    imu = _still_imu(np.eye(3), np.zeros(3))
    assert imu_stillness(imu, smooth_s=0.0)[0] > 1.0
    assert not is_still(imu, smooth_s=0.0)
    assert is_still(imu)


def test_synthetic_motion_and_short_windows_give_none() -> None:
    imu = _still_imu(np.eye(3), np.zeros(3), vibration=0.0)
    t = imu.t_s
    swing = np.stack([1.5 * np.sin(4 * t), np.cos(3 * t), 0 * t], 1)  # m/s^2 of motion
    moving = ImuSamples(imu.t_ns, imu.gyro, imu.acc + swing)
    assert not is_still(moving)
    assert static_initialize(moving) is None
    turning = ImuSamples(imu.t_ns, imu.gyro + 0.3 * np.sin(4 * t)[:, None], imu.acc)
    assert not is_still(turning)
    assert static_initialize(turning) is None
    assert static_initialize(imu.slice(0, 100)) is None  # 0.5 s < min_duration_s
    assert static_initialize(imu.slice(0, 1)) is None
    falling = ImuSamples(imu.t_ns, imu.gyro, imu.acc * 0.5)  # |f| far from g
    assert static_initialize(falling) is None


def test_bad_arguments() -> None:
    imu = _still_imu(np.eye(3), np.zeros(3))
    with pytest.raises(ConfigError):
        is_still(imu, acc_std_max=0.0)
    with pytest.raises(ConfigError):
        static_initialize(imu, gravity=-9.81)
    with pytest.raises(ConfigError):
        static_initialize(imu, min_duration_s=2.0)
    with pytest.raises(ConfigError):
        static_initialize(imu, bias_acc=np.zeros(2))
    with pytest.raises(ConfigError):
        is_still(ImuSamples(imu.t_ns[::-1].copy(), imu.gyro, imu.acc))
    with pytest.raises(ConfigError):
        rotation_from_up(np.zeros(3))


# --- real EuRoC data -------------------------------------------------------------------------

def test_real_static_excerpt_initialises() -> None:
    """V1_01_easy_static_95: the MAV on the ground, rotors spinning up (raw acc std ~1 m/s^2).

    The ground truth starts 1 s after the first IMU sample, at the end of the window. The
    accelerometer's gravity direction is 2.7 deg off the ground truth's: a fit over the whole
    V1_01 flight (specific force against the ground truth's second derivative) gives a body
    accel bias of about (-0.017, 0.543, 0.063) m/s^2, which a static window cannot tell from a
    tilt. Removing it, the tilt agrees within 0.5 deg. Pitch alone agrees within 0.3 deg; roll
    alone is not a fair measure here (pitch -68 deg amplifies it 2.7x).
    """
    root = require(EUROC_V101_STATIC) / "mav0"
    imu = read_imu_csv(root / "imu0" / "data.csv")
    gt = read_groundtruth(root / "state_groundtruth_estimate0" / "data.csv")
    s = static_initialize(imu)
    assert s is not None
    R_gt = gt.R_wb[int(np.searchsorted(gt.t_ns, s.t_ns))]
    assert abs(s.t_ns - gt.t_ns[0]) < 50_000_000
    assert _tilt_deg(s.R_wb, R_gt) < 3.0
    assert abs(_roll_pitch_deg(s.R_wb)[1] - _roll_pitch_deg(R_gt)[1]) < 1.5
    fitted_ba = np.array([-0.017, 0.543, 0.063])
    s_ba = static_initialize(imu, bias_acc=fitted_ba)
    assert s_ba is not None and _tilt_deg(s_ba.R_wb, R_gt) < 1.5
    assert np.all(np.isfinite(s.bias_gyro)) and np.linalg.norm(s.bias_gyro) < 0.15
    # The rest continues: the bias of the next second agrees.
    later = static_initialize(imu.slice(200, len(imu)))
    assert later is not None
    np.testing.assert_allclose(s.bias_gyro, later.bias_gyro, atol=2e-3)


def _real(name: str) -> tuple[ImuSamples, GroundTruth]:
    root = require(EUROC_IMU_GT / name) / "mav0"
    return (read_imu_csv(root / "imu0" / "data.csv"),
            read_groundtruth(root / "state_groundtruth_estimate0" / "data.csv"))


@pytest.fixture(scope="module")
def v102() -> tuple[ImuSamples, GroundTruth]:
    return _real("V1_02_medium")


def test_real_rest_at_start_matches_groundtruth(v102) -> None:
    """V1_02_medium's first second of ground truth is at rest: tilt and gyro bias agree with the
    ground truth's attitude and bias estimate."""
    imu, gt = v102
    i0 = int(np.searchsorted(imu.t_ns, gt.t_ns[0]))
    s = static_initialize(imu.slice(i0, len(imu)))
    assert s is not None
    k = int(np.searchsorted(gt.t_ns, s.t_ns))
    assert _tilt_deg(s.R_wb, gt.R_wb[k]) < 1.5
    assert gt.bg is not None
    np.testing.assert_allclose(s.bias_gyro, gt.bg[k], atol=5e-3)


def test_real_motion_is_not_still(v102) -> None:
    imu, gt = v102
    assert gt.v_w is not None
    speed = np.linalg.norm(gt.v_w, axis=1)
    k = int(np.argmax(speed))
    assert speed[k] > 1.0
    j = int(np.searchsorted(imu.t_ns, gt.t_ns[k])) - 100
    stretch = imu.slice(j, j + 201)
    assert not is_still(stretch)
    assert static_initialize(stretch) is None


def test_mh01_first_second_is_not_still() -> None:
    """MH_01's excerpt starts in motion at ~0.6 m/s (its IMU is synthesised, no vibration)."""
    root = require(EUROC_MH01) / "mav0"
    imu = read_imu_csv(root / "imu0" / "data.csv")
    first = imu.slice(0, int(np.searchsorted(imu.t_ns, imu.t_ns[0] + 1_000_000_000)) + 1)
    assert not is_still(first)
    assert static_initialize(imu) is None
