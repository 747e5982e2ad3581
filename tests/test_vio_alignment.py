"""Visual-inertial alignment on a synthetic sequence with known truth, and its refusals."""

from __future__ import annotations

from collections.abc import Iterator
from functools import reduce

import numpy as np
import pytest
import torch

from avio.data.imu_interp import imu_between
from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.eval.synthetic_windows import SmoothTrajectory
from avio.geometry.so3_np import so3_exp, so3_log
from avio.imu.preintegration import merge_samples
from avio.imu.propagation import propagate
from avio.vio.alignment import align_visual_inertial, spaced_frames

G = 9.81
PARAMS = ImuNoise(acc_noise_density=2e-3, gyro_noise_density=1.7e-4, acc_random_walk=3e-3,
                  gyro_random_walk=1.9e-5)
BG = np.array([0.01, -0.02, 0.015])
VIS_SCALE = 0.37  # visual units per metre (camera-centre terms): the alignment should find 1/0.37
# EuRoC's cam0 extrinsic (body = IMU frame).
EUROC_T_BC = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])
IMU_DT_NS = 5_000_000  # 200 Hz
FRAME_STEP = 10  # IMU samples per camera frame (20 Hz)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread() -> Iterator[None]:
    """Small preintegrations run faster on one thread on a shared machine; restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _trajectory(seed: int, moving: bool = True, rotating: bool = True) -> SmoothTrajectory:
    """Exciting smooth motion: accelerations of a few m/s^2, rotations of ~0.3 rad about a
    random R0."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.3, 0.6, 3) if moving else np.zeros(3)
    freq, phase = rng.uniform(1.5, 2.5, 3), rng.uniform(0, 2 * np.pi, 3)
    rot_amp = rng.uniform(0.2, 0.4, 3) if rotating else np.zeros(3)
    rot_freq, rot_phase = rng.uniform(0.8, 1.5, 3), rng.uniform(0, 2 * np.pi, 3)
    return SmoothTrajectory(amp, freq, phase, rot_amp, rot_freq, rot_phase,
                            so3_exp(rng.normal(0, 1.0, 3)))


def _make_case(seed: int = 0, n_frames: int = 15, acc_noise: float = 0.0, gyro_noise: float = 0.0,
               bias_acc: np.ndarray | None = None, vis_scale: float = VIS_SCALE,
               moving: bool = True, rotating: bool = True, vis_noise_m: float = 0.0,
               every_frame: bool = False) -> dict:
    """Ground truth, 200 Hz IMU (midpoint values, zero-order hold exact to 2nd order), visual
    poses = truth under an arbitrary similarity with ``vis_scale`` on the camera centres."""
    rng = np.random.default_rng(seed + 1000)
    tr = _trajectory(seed, moving, rotating)
    gaps = rng.integers(1, 4, n_frames - 1) * FRAME_STEP  # 0.05-0.15 s between keyframes
    if every_frame:
        gaps[:] = FRAME_STEP
    k_frames = 20 + np.r_[0, np.cumsum(gaps)]
    n_imu = k_frames[-1] + 20
    t_imu_ns = np.arange(n_imu, dtype=np.int64) * IMU_DT_NS
    t0 = rng.uniform(0, 10)  # start of the analytic time
    mid = t0 + (t_imu_ns * 1e-9 + 0.5 * IMU_DT_NS * 1e-9)
    acc = tr.specific_force(mid, G) + (0.0 if bias_acc is None else bias_acc)
    gyro = tr.gyro(mid) + BG
    acc = acc + rng.normal(0, acc_noise / np.sqrt(IMU_DT_NS * 1e-9), acc.shape)
    gyro = gyro + rng.normal(0, gyro_noise / np.sqrt(IMU_DT_NS * 1e-9), gyro.shape)
    stream = ImuSamples(t_imu_ns, gyro, acc)
    t_ns = t_imu_ns[k_frames]
    tf = t0 + t_ns * 1e-9
    R_w, p_w, v_w = tr.rotation(tf), tr.position(tf), tr.velocity(tf)
    imu = [imu_between(stream, int(a), int(b)) for a, b in zip(t_ns[:-1], t_ns[1:], strict=True)]

    Q = so3_exp(rng.normal(0, 1.5, 3))  # world -> visual frame
    tau = rng.normal(0, 3.0, 3)
    t_bc = EUROC_T_BC[:3, 3]
    c_w = p_w + R_w @ t_bc
    c_w = c_w + rng.normal(0, vis_noise_m, c_w.shape)
    R_v = Q @ R_w
    c_v = vis_scale * c_w @ Q.T + tau
    p_v = c_v - R_v @ t_bc
    return dict(t_ns=t_ns, R_v=R_v, p_v=p_v, imu=imu, R_w=R_w, p_w=p_w, v_w=v_w, Q=Q)


def _align(case: dict, **kw: object):  # noqa: ANN202
    return align_visual_inertial(case["t_ns"], case["R_v"], case["p_v"], EUROC_T_BC,
                                 case["imu"], PARAMS, **kw)


def _errors(case: dict, res) -> dict:  # noqa: ANN001
    """Scale error (relative), gravity direction error (deg), gyro bias error (relative) and
    the world states' errors after the free yaw."""
    g_true_v = case["Q"] @ np.array([0.0, 0.0, -G])
    cosang = g_true_v @ res.gravity_v / (G * np.linalg.norm(res.gravity_v))
    # The estimated world is the true one turned about z (both gravity aligned): find the yaw.
    D = res.R_wb[0] @ case["R_w"][0].T
    yaw = np.arctan2(D[1, 0], D[0, 0])
    Rz = so3_exp(np.array([0.0, 0.0, yaw]))
    p_true = (case["p_w"] - case["p_w"][0]) @ Rz.T
    return dict(
        scale=abs(res.scale * VIS_SCALE - 1.0),
        gravity_deg=float(np.degrees(np.arccos(np.clip(cosang, -1, 1)))),
        bias=float(np.linalg.norm(res.bias_gyro - BG) / np.linalg.norm(BG)),
        tilt_deg=float(np.degrees(np.linalg.norm(so3_log(Rz.T @ D)))),
        rot_deg=float(np.degrees(np.abs(so3_log(
            np.swapaxes(Rz @ case["R_w"], -1, -2) @ res.R_wb)).max())),
        pos_m=float(np.abs(res.p_wb - p_true).max()),
        vel_ms=float(np.abs(res.v_w - case["v_w"] @ Rz.T).max()),
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_scale_gravity_and_gyro_bias(seed: int) -> None:
    case = _make_case(seed)
    res = _align(case)
    assert res.ok, res.reason
    e = _errors(case, res)
    assert e["scale"] < 0.01, e
    assert e["gravity_deg"] < 0.5, e
    assert e["bias"] < 0.1, e
    # The aligned metric states equal the truth up to the free yaw (exact IMU here).
    assert e["tilt_deg"] < 0.5 and e["rot_deg"] < 0.5, e
    assert e["pos_m"] < 0.02 and e["vel_ms"] < 0.02, e
    # World frame conventions: gravity along -z, first body frame at the origin with zero yaw.
    np.testing.assert_allclose(res.R_wv @ res.gravity_v, [0, 0, -G], atol=1e-9)
    np.testing.assert_allclose(res.p_wb[0], 0.0, atol=1e-12)
    assert abs(res.R_wb[0][1, 0]) < 1e-12
    assert res.residual < 1e-3 and res.scale_rel_std < 0.05


def test_exact_on_imu_consistent_states() -> None:
    """Truth made by propagating the IMU itself (no discretisation error): the alignment is
    exact up to the gyro-bias stopping tolerance (1e-6 rad/s), which pins its algebra
    (extrinsic terms, signs, the world frame)."""
    case = _make_case(13)
    R, p, v = case["R_w"][0], case["p_w"][0], case["v_w"][0]
    Rs, ps, vs = [R], [p], [v]
    for seg in case["imu"]:
        R, p, v = propagate(R, p, v, seg, np.zeros(3), BG, PARAMS)
        Rs.append(R)
        ps.append(p)
        vs.append(v)
    case["R_w"], case["p_w"], case["v_w"] = np.stack(Rs), np.stack(ps), np.stack(vs)
    t_bc = EUROC_T_BC[:3, 3]
    case["R_v"] = case["Q"] @ case["R_w"]
    c_v = VIS_SCALE * (case["p_w"] + case["R_w"] @ t_bc) @ case["Q"].T + 1.0
    case["p_v"] = c_v - case["R_v"] @ t_bc
    res = _align(case)
    assert res.ok, res.reason
    e = _errors(case, res)
    assert e["scale"] < 1e-7 and e["gravity_deg"] < 1e-4 and e["bias"] < 1e-4, e
    assert e["pos_m"] < 1e-6 and e["vel_ms"] < 1e-6 and e["rot_deg"] < 1e-4, e


def test_with_imu_noise() -> None:
    case = _make_case(3, acc_noise=PARAMS.acc_noise_density,
                      gyro_noise=PARAMS.gyro_noise_density)
    res = _align(case)
    assert res.ok, res.reason
    e = _errors(case, res)
    assert e["scale"] < 0.01 and e["gravity_deg"] < 0.5 and e["bias"] < 0.1, e


def test_with_visual_noise() -> None:
    """0.3 mm of camera-centre noise per frame (the frames are 0.05-0.15 s apart): the scale
    comes out within 2 % (1 mm would give ~3-5 %: the scale rests on second differences)."""
    case = _make_case(4, acc_noise=PARAMS.acc_noise_density,
                      gyro_noise=PARAMS.gyro_noise_density, vis_noise_m=3e-4)
    res = _align(case)
    assert res.ok, res.reason
    e = _errors(case, res)
    assert e["scale"] < 0.02 and e["gravity_deg"] < 0.5 and e["bias"] < 0.1, e


def _subset(case: dict, keep: list[int]) -> dict:
    """The case on the frames ``keep`` (increasing), the IMU merged across the ones left out."""
    out = {k: v[keep] for k, v in case.items() if k not in ("imu", "Q")}
    imu = [reduce(merge_samples, case["imu"][a:b]) for a, b in zip(keep[:-1], keep[1:],
                                                                    strict=True)]
    return {**out, "imu": imu, "Q": case["Q"]}


@pytest.mark.parametrize("seed", [5, 6])
def test_spaced_frames_remove_the_scale_bias_of_noisy_bootstraps(seed: int) -> None:
    """3 mm of camera-centre noise on every frame of a 2-s, 20 Hz bootstrap: the scale
    multiplies the noisy 50 ms displacements and comes out far too small (0.29x / 0.45x
    measured); on frames 0.25 s apart (``spaced_frames``, what the VIO aligns on) it is within
    1 % (0.996 / 0.992)."""
    case = _make_case(seed, n_frames=41, vis_noise_m=3e-3, every_frame=True,
                      acc_noise=PARAMS.acc_noise_density, gyro_noise=PARAMS.gyro_noise_density)
    every = _align(case, max_scale_rel_std=1.0)
    times = {i: int(t) for i, t in enumerate(case["t_ns"])}
    keep = spaced_frames(list(range(len(case["t_ns"]))), times, 0.25)
    assert keep[-1] == len(case["t_ns"]) - 1 and np.all(np.diff(case["t_ns"][keep]) >= 2.45e8)
    spaced = _align(_subset(case, keep), max_scale_rel_std=1.0)
    assert spaced.ok, spaced.reason
    assert abs(spaced.scale * VIS_SCALE - 1) < 0.05
    assert every.scale * VIS_SCALE < 0.8


def test_spaced_frames() -> None:
    t = {f: f * 50_000_000 + (1000 if f % 2 else 0) for f in range(12)}
    assert spaced_frames(list(range(12)), t, 0.25) == [1, 6, 11]
    assert spaced_frames(list(range(12)), t, 0.0) == list(range(12))
    assert spaced_frames([3], t, 0.25) == [3]
    assert spaced_frames([], t, 0.25) == []


def test_accel_bias_prior_is_used() -> None:
    ba = np.array([0.2, -0.15, 0.1])
    case = _make_case(5, bias_acc=ba)
    res = _align(case, bias_acc=ba)
    assert res.ok, res.reason
    e = _errors(case, res)
    assert e["scale"] < 0.01 and e["gravity_deg"] < 0.5 and e["bias"] < 0.1, e
    np.testing.assert_array_equal(res.bias_acc, ba)


def test_points_and_inverse_depths_follow_the_scale() -> None:
    case = _make_case(6)
    res = _align(case)
    assert res.ok, res.reason
    # Camera centres are map points of the visual frame: they land on the metric cameras.
    c_v = case["p_v"] + case["R_v"] @ EUROC_T_BC[:3, 3]
    c_w = res.p_wb + res.R_wb @ EUROC_T_BC[:3, 3]
    np.testing.assert_allclose(res.point_to_world(c_v), c_w, atol=1e-9)
    np.testing.assert_allclose(res.metric_inverse_depth(np.array([0.5])), 0.5 / res.scale)


def test_refuses_a_platform_at_rest() -> None:
    case = _make_case(7, moving=False, rotating=False, acc_noise=PARAMS.acc_noise_density,
                      gyro_noise=PARAMS.gyro_noise_density, vis_noise_m=1e-3)
    res = _align(case)
    assert not res.ok
    assert "scale" in res.reason


def test_refuses_pure_rotation() -> None:
    case = _make_case(8, moving=False, acc_noise=PARAMS.acc_noise_density,
                      gyro_noise=PARAMS.gyro_noise_density, vis_noise_m=1e-3)
    res = _align(case)
    assert not res.ok
    assert "scale" in res.reason


def test_refuses_a_negative_scale() -> None:
    res = _align(_make_case(9, vis_scale=-VIS_SCALE))
    assert not res.ok
    assert "scale" in res.reason and "sign" in res.reason


def test_refuses_rotations_that_disagree_with_the_gyro() -> None:
    """A grossly wrong camera-IMU rotation (axes permuted by 90 deg) turns the visual relative
    rotations' axes: no gyro bias explains them. (A few degrees stay below the threshold.)"""
    case = _make_case(12)
    Rx = so3_exp(np.array([np.radians(90.0), 0.0, 0.0]))
    case["R_v"] = case["R_v"] @ Rx  # body rotations seen through a rotated extrinsic
    res = _align(case)
    assert not res.ok
    assert "rotations disagree" in res.reason


def test_refuses_a_large_residual() -> None:
    case = _make_case(4, vis_noise_m=3e-4)
    res = _align(case, max_residual=1e-3)
    assert not res.ok
    assert "residual" in res.reason


def test_refuses_inconsistent_motion() -> None:
    """Visual poses of another trajectory: gravity or residual checks fail, never ok."""
    case = _make_case(10)
    other = _make_case(11)
    case["R_v"], case["p_v"] = other["R_v"], other["p_v"]
    res = _align(case)
    assert not res.ok and res.reason


def test_bad_arguments() -> None:
    case = _make_case(0, n_frames=5)
    with pytest.raises(ConfigError):
        align_visual_inertial(case["t_ns"][:3], case["R_v"][:3], case["p_v"][:3], EUROC_T_BC,
                              case["imu"][:2], PARAMS)
    with pytest.raises(ConfigError):
        align_visual_inertial(case["t_ns"], case["R_v"], case["p_v"], EUROC_T_BC,
                              case["imu"][:-1], PARAMS)
    with pytest.raises(ConfigError):
        align_visual_inertial(case["t_ns"], case["R_v"], case["p_v"], EUROC_T_BC,
                              case["imu"][::-1], PARAMS)
    with pytest.raises(ConfigError):
        align_visual_inertial(case["t_ns"], case["R_v"], case["p_v"], EUROC_T_BC[:3],
                              case["imu"], PARAMS)
    with pytest.raises(ConfigError):
        align_visual_inertial(case["t_ns"], case["R_v"], case["p_v"], EUROC_T_BC,
                              case["imu"], PARAMS, min_scale=-1.0)
