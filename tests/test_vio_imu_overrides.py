"""VioConfig's IMU-model knobs (issue 41): the noise and random-walk scale factors and the
gravity override reach the tracker's noise and the GTSAM preintegration parameters; the
camera-IMU time offset shifts every image's time against the IMU; the defaults change nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avio.config_io import config_from_dict
from avio.data import open_sequence
from avio.data.types import ImuNoise
from avio.errors import ConfigError
from avio.frontend.oracle import OracleFrontend
from avio.imu.params import combined_preintegration_params
from avio.vio.run import make_frontend, run_visual_inertial
from avio.vio.visual_inertial import VioConfig, VisualInertialOdometry

NOISE = ImuNoise(acc_noise_density=2.0e-3, gyro_noise_density=1.7e-4, acc_random_walk=3.0e-3,
                 gyro_random_walk=1.9e-5)


def test_default_imu_knobs_double_the_white_noise_and_hold_samples_centered() -> None:
    cfg = VioConfig()
    assert (cfg.imu_noise_scale, cfg.imu_walk_scale, cfg.gravity) == (2.0, 1.0, None)
    assert cfg.image_time_offset_s == 0.0 and cfg.imu_centered_hold
    noise = cfg.imu_noise(NOISE)
    assert noise.acc_noise_density == 2 * NOISE.acc_noise_density
    assert noise.gyro_noise_density == 2 * NOISE.gyro_noise_density
    assert (noise.acc_random_walk, noise.gyro_random_walk) == (NOISE.acc_random_walk,
                                                               NOISE.gyro_random_walk)
    plain = VioConfig(imu_noise_scale=1.0)
    assert plain.imu_noise(NOISE) is NOISE  # 1.0: the file's noise as it is


def test_noise_scales_and_gravity_reach_the_gtsam_params() -> None:
    cfg = config_from_dict({"imu_noise_scale": 3.0, "imu_walk_scale": 10.0, "gravity": 9.8066},
                           VioConfig)
    vio = VisualInertialOdometry(make_frontend("klt"),
                                 np.array([200.0, 200.0, 188.0, 120.0]), np.eye(4), (376, 240),
                                 NOISE, cfg)
    noise = vio.imu_cfg.noise
    assert vio.params == noise
    assert noise.acc_noise_density == pytest.approx(3 * NOISE.acc_noise_density)
    assert noise.gyro_noise_density == pytest.approx(3 * NOISE.gyro_noise_density)
    assert noise.acc_random_walk == pytest.approx(10 * NOISE.acc_random_walk)
    assert noise.gyro_random_walk == pytest.approx(10 * NOISE.gyro_random_walk)
    assert noise.integration_sigma == NOISE.integration_sigma
    assert noise.gravity == 9.8066
    p = combined_preintegration_params(noise)
    np.testing.assert_allclose(p.getAccelerometerCovariance(),
                               np.eye(3) * (3 * NOISE.acc_noise_density) ** 2)
    np.testing.assert_allclose(p.getGyroscopeCovariance(),
                               np.eye(3) * (3 * NOISE.gyro_noise_density) ** 2)
    np.testing.assert_allclose(p.getBiasAccCovariance(),
                               np.eye(3) * (10 * NOISE.acc_random_walk) ** 2)
    np.testing.assert_allclose(p.getBiasOmegaCovariance(),
                               np.eye(3) * (10 * NOISE.gyro_random_walk) ** 2)
    np.testing.assert_allclose(np.asarray(p.n_gravity).ravel(), [0.0, 0.0, -9.8066])


@pytest.mark.parametrize("bad", [{"imu_noise_scale": 0.0}, {"imu_walk_scale": -1.0},
                                 {"gravity": 0.0}, {"image_time_offset_s": 2.0},
                                 {"imu_noise_scale": float("nan")}])
def test_bad_imu_knobs_raise(bad: dict) -> None:
    with pytest.raises(ConfigError):
        VioConfig(**bad)


@pytest.mark.slow
def test_time_offset_shifts_the_image_times_against_the_imu(room_4s: Path) -> None:
    n = 30  # the static start at 1 s, then a few tracked frames
    with open_sequence(room_4s) as seq:
        runs = {dt: run_visual_inertial(seq, OracleFrontend(seq),
                                        VioConfig(image_time_offset_s=dt), max_frames=n,
                                        progress=False)
                for dt in (0.0, 0.005, -0.0025)}
        frames = seq.frame_times_ns[:n]
    for dt, run in runs.items():
        assert len(run["t_ns"]) == n
        np.testing.assert_array_equal(run["t_ns"], frames + int(round(dt * 1e9)))
        assert run["init"] is not None
        assert run["init"]["t_ns"] == runs[0.0]["init"]["t_ns"] + int(round(dt * 1e9))


def test_centered_hold_moves_the_imu_back_half_a_period_not_the_images(room_4s: Path) -> None:
    from avio.data.sequence import AslFolderSource, find_calibration
    from avio.vio import StreamingVio

    source = AslFolderSource(room_4s)
    imu = source.imu
    streams = {c: StreamingVio.from_calibration(find_calibration(room_4s), frontend="klt",
                                                config=VioConfig(imu_centered_hold=c))
               for c in (False, True)}
    for stream in streams.values():
        stream.add_imu_batch(imu.t_ns[:50], imu.gyro[:50], imu.acc[:50])
    half = int(round(0.5e9 / streams[True].tracker.params.rate_hz))
    assert half == 2_500_000 and streams[False].imu_shift_ns == 0
    np.testing.assert_array_equal(streams[False]._imu.samples().t_ns, imu.t_ns[:50])
    np.testing.assert_array_equal(streams[True]._imu.samples().t_ns, imu.t_ns[:50] - half)
    np.testing.assert_array_equal(streams[True]._imu.samples().acc, imu.acc[:50])
    with open_sequence(room_4s) as seq:
        run = run_visual_inertial(seq, OracleFrontend(seq), VioConfig(imu_centered_hold=True),
                                  max_frames=30, progress=False)
        np.testing.assert_array_equal(run["t_ns"], seq.frame_times_ns[:30])
