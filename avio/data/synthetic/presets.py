"""Named motion and sensor presets: drone-like (EuRoC) and handheld (TUM-VI) sequences."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.data.types import ImuNoise, PinholeCamera
from avio.errors import ConfigError

# EuRoC MH_01 cam0 extrinsic T_BS (camera -> body) and its pinhole intrinsics at 752 x 480.
EUROC_T_BC = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])
EUROC_CAMERA = PinholeCamera(458.654, 457.296, 367.215, 248.375, 752, 480)
CAMERA_RATE_HZ = 20.0
IMU_RATE_HZ = 200.0


@dataclass(frozen=True)
class MotionPreset:
    """How a platform moves (amplitudes fill a fraction of the scene's free box)."""

    hover_s: float  # at rest before moving
    ramp_s: float  # smooth start of the motion
    mean_speed: float  # m/s, at aggressiveness 1
    max_speed: float  # m/s cap, at aggressiveness 1
    pos_freq_hz: tuple[float, float]  # band of the position sinusoids before speed scaling
    z_fill: float  # fraction of the free box half-height used
    yaw_amp: float  # rad, sum of yaw sinusoid amplitudes
    yaw_freq_hz: tuple[float, float]
    tilt_amp: float  # rad, roll/pitch sinusoid amplitudes
    tilt_freq_hz: tuple[float, float]
    pitch0: float  # rad, constant pitch about the level frame's y axis (+ looks down)
    bob_amp: float  # m, vertical walking bob
    bob_freq_hz: float  # step frequency
    jitter_amp: float  # rad, fast small rotations (hand tremor, airframe)
    jitter_freq_hz: tuple[float, float]


@dataclass(frozen=True)
class SensorPreset:
    """IMU noise model and the spread of the initial biases."""

    noise: ImuNoise
    gyro_bias_sigma: float  # rad/s
    acc_bias_sigma: float  # m/s^2


@dataclass(frozen=True)
class Preset:
    """A named combination of motion, IMU and default scene."""

    name: str
    motion: MotionPreset
    sensor: SensorPreset
    scene: str


PRESETS: dict[str, Preset] = {
    "euroc_like": Preset(
        "euroc_like",
        MotionPreset(
            hover_s=1.5, ramp_s=2.5, mean_speed=0.9, max_speed=1.6, pos_freq_hz=(0.03, 0.12),
            z_fill=0.6, yaw_amp=0.9, yaw_freq_hz=(0.03, 0.1), tilt_amp=0.06,
            tilt_freq_hz=(0.1, 0.4), pitch0=0.0, bob_amp=0.0, bob_freq_hz=1.0,
            jitter_amp=0.003, jitter_freq_hz=(1.0, 3.0),
        ),
        # ADIS16448 (EuRoC imu0/sensor.yaml)
        SensorPreset(ImuNoise(gyro_noise_density=1.6968e-04, gyro_random_walk=1.9393e-05,
                              acc_noise_density=2.0e-3, acc_random_walk=3.0e-3,
                              rate_hz=IMU_RATE_HZ), 0.02, 0.08),
        "room",
    ),
    "tumvi_like": Preset(
        "tumvi_like",
        MotionPreset(
            hover_s=1.0, ramp_s=1.5, mean_speed=0.8, max_speed=1.5, pos_freq_hz=(0.04, 0.15),
            z_fill=0.3, yaw_amp=1.6, yaw_freq_hz=(0.05, 0.2), tilt_amp=0.25,
            tilt_freq_hz=(0.1, 0.5), pitch0=0.12, bob_amp=0.025, bob_freq_hz=1.8,
            jitter_amp=0.005, jitter_freq_hz=(1.0, 2.5),
        ),
        # BMI160 (TUM-VI calibration)
        SensorPreset(ImuNoise(gyro_noise_density=1.6e-4, gyro_random_walk=2.2e-5,
                              acc_noise_density=2.8e-3, acc_random_walk=8.6e-4,
                              rate_hz=IMU_RATE_HZ), 0.005, 0.05),
        "room",
    ),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``, or a ConfigError listing the known ones."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return PRESETS[name]
