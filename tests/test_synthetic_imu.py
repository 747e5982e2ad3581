"""Synthetic IMU: exact derivatives, noise statistics, GTSAM preintegration against the truth."""

from __future__ import annotations

import dataclasses
import functools

import gtsam
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.data.synthetic import Knobs, generate_sequence, plan_sequence
from avio.data.synthetic.imu_synth import synthesize_imu
from avio.data.synthetic.motion import random_trajectory
from avio.data.synthetic.presets import PRESETS, get_preset
from avio.data.synthetic.scene import build_scene
from avio.data.types import ImuNoise
from avio.errors import ArgumentError, ConfigError
from avio.geometry import so3 as so3_torch
from avio.geometry.so3_np import so3_exp, so3_right_jacobian

SMALL = {"width": 64, "height": 40, "texture_size": 64, "texture_set": "brick,grass"}
BURST = {"rotation_burst_deg": 90.0, "rotation_burst_s": 0.5, "rotation_burst_at_s": 5.0}


@pytest.fixture(scope="module")
def sequences(tmp_path_factory) -> dict:
    """Short tiny-image sequences (9 s) with IMU noise on/off and both samplings."""
    root = tmp_path_factory.mktemp("synth_imu")
    cases = {
        "euroc_noisy": ("euroc_like", {"imu_noise": 1.0}),
        "euroc_clean": ("euroc_like", {"imu_noise": 0.0}),
        "euroc_interval": ("euroc_like", {"imu_noise": 0.0, "imu_sampling": "interval"}),
        "tumvi_interval": ("tumvi_like", {"imu_noise": 0.0, "imu_sampling": "interval"}),
        "euroc_burst_interval": ("euroc_like", {"imu_noise": 0.0, "imu_sampling": "interval",
                                                **BURST}),
    }
    out = {}
    for name, (preset, kn) in cases.items():
        generate_sequence(root / name, preset, 9.0, seed=5, progress=False, **SMALL, **kn)
        out[name] = root / name / "mav0"
    return out


def _preintegration_errors(mav, window_s: float = 1.0, start_s: float = 3.0) -> np.ndarray:
    """(dp, dv, dR) of GTSAM preintegration from ground-truth states over sliding windows."""
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    assert np.array_equal(imu.t_ns, gt.t_ns)
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    n = int(round(window_s * 200))
    errs = []
    for i0 in range(int(start_s * 200), len(imu) - n - 1, 50):
        bias = gtsam.imuBias.ConstantBias(gt.ba[i0], gt.bg[i0])
        pim = gtsam.PreintegratedImuMeasurements(params, bias)
        for k in range(i0, i0 + n):
            dt = (imu.t_ns[k + 1] - imu.t_ns[k]) * 1e-9
            pim.integrateMeasurement(imu.acc[k], imu.gyro[k], dt)
        s0 = gtsam.NavState(gtsam.Rot3(gt.R_wb[i0]), gt.p_wb[i0], gt.v_w[i0])
        s1 = pim.predict(s0, bias)
        j = i0 + n
        dr = gtsam.Rot3.Logmap(s1.attitude().between(gtsam.Rot3(gt.R_wb[j])))
        errs.append((np.linalg.norm(s1.position() - gt.p_wb[j]),
                     np.linalg.norm(s1.velocity() - gt.v_w[j]), np.linalg.norm(dr)))
    assert len(errs) >= 10
    return np.array(errs)


def test_preintegration_with_noise_within_1cm(sequences):
    err = _preintegration_errors(sequences["euroc_noisy"])
    assert err[:, 0].max() < 0.01
    assert err[:, 2].max() < 3e-3


def test_preintegration_noise_free_instant_sampling(sequences):
    # Analytic samples: only GTSAM's zero-order-hold discretisation remains (a few mm at most).
    err = _preintegration_errors(sequences["euroc_clean"])
    assert err[:, 0].max() < 3e-3
    assert np.median(err[:, 0]) < 1.5e-3
    assert err[:, 2].max() < 1e-3


# The burst (90 deg in 0.5 s, 5.9 rad/s): GTSAM's first-order update of its rotation tangent
# leaves ~1e-4 rad and 7e-5 m over a window through it; the samples themselves are exact
# (test_burst_interval_gyro_composes_to_the_true_rotation).
@pytest.mark.parametrize("name, tol_p", [("euroc_interval", 2e-5), ("tumvi_interval", 5e-4),
                                         ("euroc_burst_interval", 1.5e-4)])
def test_preintegration_noise_free_interval_sampling_is_tight(sequences, name, tol_p):
    err = _preintegration_errors(sequences[name])
    assert err[:, 0].max() < tol_p
    assert err[:, 1].max() < 20 * tol_p


def test_burst_interval_gyro_composes_to_the_true_rotation(sequences):
    mav = sequences["euroc_burst_interval"]
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    i0, i1 = 4 * 200, 6 * 200  # 4 s to 6 s, the burst at 5 - 5.5 s
    R = gt.R_wb[i0]
    for k in range(i0, i1):
        dt = (imu.t_ns[k + 1] - imu.t_ns[k]) * 1e-9
        R = R @ Rotation.from_rotvec((imu.gyro[k] - gt.bg[k]) * dt).as_matrix()
    assert np.linalg.norm(Rotation.from_matrix(R.T @ gt.R_wb[i1]).as_rotvec()) < 1e-9
    rate = np.linalg.norm(imu.gyro[i0:i1] - gt.bg[i0:i1], axis=1)
    assert rate.max() > 5.0  # the burst's 5.9 rad/s plus the slow motion's own rate


def test_ground_truth_biases_and_sensor_yaml(sequences):
    mav = sequences["euroc_noisy"]
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    assert gt.has_biases and gt.v_w is not None
    noise = read_imu_noise(mav / "imu0" / "sensor.yaml")
    assert noise.gyro_noise_density == pytest.approx(1.6968e-04)
    assert noise.acc_random_walk == pytest.approx(3.0e-3)
    assert noise.rate_hz == 200.0
    # The biases walk (noise on) but stay small; with noise off they are constant.
    assert np.abs(np.diff(gt.ba, axis=0)).max() > 0
    clean = read_groundtruth(sequences["euroc_clean"] / "state_groundtruth_estimate0" / "data.csv")
    assert np.ptp(clean.ba, axis=0).max() == 0 and np.ptp(clean.bg, axis=0).max() == 0


def test_hover_start_is_static_and_gravity_aligned(sequences):
    mav = sequences["euroc_clean"]
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    still = slice(0, 250)  # hover lasts 1.5 s
    assert np.abs(gt.v_w[still]).max() < 1e-12
    np.testing.assert_allclose(imu.acc[still] - gt.ba[still], np.tile([9.81, 0, 0], (250, 1)),
                               atol=0.07 * 9.81)  # body x up, tilt <= 0.066 rad
    assert np.linalg.norm(imu.acc[still] - gt.ba[still], axis=1) == pytest.approx(9.81, abs=1e-9)


def _trajectory(preset: str, seed: int, aggressiveness: float = 1.0):
    rng = np.random.default_rng(seed)
    scene = build_scene("room", rng, 8)
    tr = random_trajectory(rng, get_preset(preset).motion, scene.free_lo, scene.free_hi, 30.0,
                           aggressiveness)
    return scene, tr


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_derivatives_match_finite_differences(preset, seed):
    _, tr = _trajectory(preset, seed)
    t = np.linspace(0.0, 30.0, 301)
    h = 1e-5
    a, b, c = tr.evaluate(t - h), tr.evaluate(t + h), tr.evaluate(t)
    w_fd = Rotation.from_matrix(np.einsum("nji,njk->nik", a.R_wb, b.R_wb)).as_rotvec() / (2 * h)
    np.testing.assert_allclose(c.omega_b, w_fd, atol=1e-7)
    np.testing.assert_allclose(c.v_w, (b.p_wb - a.p_wb) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(c.a_w, (b.v_w - a.v_w) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", c.R_wb, c.R_wb),
                               np.tile(np.eye(3), (301, 1, 1)), atol=1e-12)


@functools.cache
def _base_trajectory():
    return _trajectory("euroc_like", 0)[1]


def _burst_times(t0: float, seconds: float) -> np.ndarray:
    return np.linspace(max(t0 - 0.2, 0.0), t0 + seconds + 0.2, 241)


@settings(max_examples=40, deadline=None)
@given(t0=st.floats(0.0, 25.0), seconds=st.floats(0.05, 2.0),
       deg=st.floats(-170.0, 170.0).filter(lambda d: abs(d) > 1.0))
def test_yaw_burst_rate_is_exact_and_turns_by_its_angle(t0, seconds, deg):
    base = _base_trajectory()
    rad = np.radians(deg)
    tr = dataclasses.replace(base, burst_t0=t0, burst_s=seconds, burst_rad=rad)
    t = _burst_times(t0, seconds)
    h = 1e-5
    a, b, c, c0 = tr.evaluate(t - h), tr.evaluate(t + h), tr.evaluate(t), base.evaluate(t)
    w_fd = Rotation.from_matrix(np.einsum("nji,njk->nik", a.R_wb, b.R_wb)).as_rotvec() / (2 * h)
    peak = 1.875 * abs(rad) / seconds  # s'(1/2) = 15/8 for s(u) = u^3 (10 - 15 u + 6 u^2)
    # Central differences: truncation ~ h^2 / 6 x 60 |rad| / seconds^3, < 1e-6 of the peak.
    np.testing.assert_allclose(c.omega_b, w_fd, rtol=0, atol=1e-6 * peak + 1e-7)
    # The burst turns about world z only: R R0^T = Rz(turn), from 0 before to rad after.
    turn = Rotation.from_matrix(np.einsum("nij,nkj->nik", c.R_wb, c0.R_wb)).as_rotvec()
    np.testing.assert_allclose(turn[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(turn[t <= t0, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(turn[t >= t0 + seconds, 2], rad, atol=1e-12)
    assert np.all(np.diff(turn[:, 2]) * np.sign(rad) >= -1e-12)  # monotonic
    # The extra body rate is the yaw rate about the (tilted) world z: its norm is |s'| rad / s.
    extra = np.linalg.norm(c.omega_b - c0.omega_b, axis=1)
    assert extra.max() <= peak * (1 + 1e-12)
    mid = tr.evaluate(np.array([t0 + 0.5 * seconds])).omega_b - base.evaluate(
        np.array([t0 + 0.5 * seconds])).omega_b
    assert np.linalg.norm(mid) == pytest.approx(peak, rel=1e-9)
    # Orientation only: the position, velocity and acceleration are the burst-free ones.
    for name in ("p_wb", "v_w", "a_w"):
        assert np.array_equal(getattr(c, name), getattr(c0, name))


def test_zero_burst_changes_nothing():
    base = _base_trajectory()
    t = np.linspace(0.0, 30.0, 3001)
    s0 = base.evaluate(t)
    for tr in (dataclasses.replace(base, burst_t0=4.0, burst_s=1.0, burst_rad=0.0),
               dataclasses.replace(base, burst_t0=4.0, burst_s=0.0, burst_rad=0.0)):
        s1 = tr.evaluate(t)
        for f in dataclasses.fields(s0):
            assert np.array_equal(getattr(s1, f.name), getattr(s0, f.name))
    # Knobs: the other burst knobs do nothing without an angle, and are then not recorded.
    kn = Knobs(rotation_burst_s=2.0, rotation_burst_at_s=1.0)
    p0, p1 = plan_sequence("euroc_like", 2.0, 3, Knobs()), plan_sequence("euroc_like", 2.0, 3, kn)
    assert p1.trajectory.burst_rad == 0.0
    for name in ("R_wb", "omega_b", "p_wb"):
        assert np.array_equal(getattr(p1.states, name), getattr(p0.states, name))
    assert np.array_equal(p1.imu.gyro, p0.imu.gyro) and np.array_equal(p1.imu.acc, p0.imu.acc)
    assert kn.to_dict() == Knobs().to_dict() and "rotation_burst_s" not in kn.to_dict()
    assert Knobs(rotation_burst_deg=30.0).to_dict()["rotation_burst_at_s"] == 5.0


def test_burst_knobs_reach_the_imu():
    kn = Knobs(imu_noise=0.0, imu_bias=0.0, **BURST)
    p0 = plan_sequence("euroc_like", 8.0, 4, Knobs(imu_noise=0.0, imu_bias=0.0))
    p1 = plan_sequence("euroc_like", 8.0, 4, kn)
    assert p1.trajectory.burst_rad == pytest.approx(np.pi / 2)
    extra = np.linalg.norm(p1.imu.gyro - p0.imu.gyro, axis=1)
    t = p1.states.t
    assert np.all(extra[(t <= 5.0) | (t >= 5.5)] == 0)
    assert extra.max() == pytest.approx(1.875 * np.pi / 2 / 0.5, rel=1e-3)  # 5.9 rad/s
    # A pure rotation: the specific force is the same vector, seen from the turned body.
    assert np.array_equal(p1.imu.acc[t <= 5.0], p0.imu.acc[t <= 5.0])
    f0 = np.einsum("nij,nj->ni", p0.states.R_wb, p0.imu.acc)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", p1.states.R_wb, p1.imu.acc), f0,
                               atol=1e-12)


@pytest.mark.parametrize("values, match", [
    ({"rotation_burst_s": -0.5}, "rotation_burst_s must be positive"),
    ({"rotation_burst_s": 0.0, "rotation_burst_deg": 90.0}, "rotation_burst_s must be positive"),
    ({"rotation_burst_at_s": -1.0}, "rotation_burst_at_s"),
    ({"rotation_burst_deg": float("nan")}, "rotation_burst_deg must be finite"),
])
def test_bad_burst_knobs_raise_config_error(values, match):
    with pytest.raises(ConfigError, match=match):
        Knobs.from_dict(values)
    with pytest.raises(ArgumentError, match="positive duration"):
        dataclasses.replace(_base_trajectory(), burst_s=0.0, burst_rad=1.0)


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("seed", [0, 3, 7])
def test_trajectory_stays_in_free_box_with_plausible_speed(preset, seed):
    scene, tr = _trajectory(preset, seed)
    s = tr.evaluate(np.arange(0, 60.0, 0.01))
    assert np.all(s.p_wb >= scene.free_lo) and np.all(s.p_wb <= scene.free_hi)
    speed = np.linalg.norm(s.v_w, axis=1)
    moving = s.t > 5.0
    assert 0.3 < speed[moving].mean() < 1.6
    assert speed.max() < 2.5
    # Faster motion with the aggressiveness knob.
    _, fast = _trajectory(preset, seed, aggressiveness=2.0)
    f = fast.evaluate(np.arange(0, 60.0, 0.01))
    assert np.linalg.norm(f.v_w, axis=1)[moving].mean() > 1.5 * speed[moving].mean()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_numpy_so3_matches_shared_torch_so3(w):
    w = np.array(w)
    if np.linalg.norm(w) > 3.1:
        w *= 3.1 / np.linalg.norm(w)
    wt = torch.tensor(w, dtype=torch.float64)
    np.testing.assert_allclose(so3_exp(w), so3_torch.exp(wt).numpy(), atol=1e-12)
    np.testing.assert_allclose(so3_right_jacobian(w), so3_torch.right_jacobian(wt).numpy(),
                               atol=1e-12)


def test_noise_and_bias_walk_statistics():
    _, tr = _trajectory("euroc_like", 0)
    s = tr.evaluate(np.arange(40000) / 200.0)
    noise = ImuNoise(gyro_noise_density=2e-4, gyro_random_walk=3e-5, acc_noise_density=2e-3,
                     acc_random_walk=3e-3, rate_hz=200.0)
    zero = np.zeros(3)
    clean = synthesize_imu(s, noise, np.random.default_rng(1), zero, zero, noise_scale=0.0)
    noisy = synthesize_imu(s, noise, np.random.default_rng(1), zero, zero, noise_scale=1.0)
    white_g = noisy.gyro - clean.gyro - noisy.bg
    white_a = noisy.acc - clean.acc - noisy.ba
    assert white_g.std() == pytest.approx(2e-4 * np.sqrt(200), rel=0.03)
    assert white_a.std() == pytest.approx(2e-3 * np.sqrt(200), rel=0.03)
    assert np.diff(noisy.bg, axis=0).std() == pytest.approx(3e-5 / np.sqrt(200), rel=0.03)
    assert np.diff(noisy.ba, axis=0).std() == pytest.approx(3e-3 / np.sqrt(200), rel=0.03)
    assert np.array_equal(clean.bg, np.zeros_like(clean.bg))
