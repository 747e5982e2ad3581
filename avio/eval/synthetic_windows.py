"""Synthetic sliding windows: a smooth trajectory, a random 3-D scene, noisy edges and IMU.

A benchmark fixture, shipped in the package because ``scripts/compare_solvers.py``,
``avio.eval.benchmark`` and ``avio.eval.profiling`` build their windows with it; the solver tests
use it too. Windows recorded from a real run (``backend.window.save_window``) can replace it.
Ground truth is perturbed by realistic noise (pose, velocity, inverse depth, bias); edges come
from the true depth plus pixel noise and a fraction of gross outliers (with low confidence), IMU
from the analytic trajectory plus EuRoC-like white noise and a constant per-window bias.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avio.backend.window import ImuConfig, Window
from avio.data.calibration import read_camera_calibration
from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.data.imu_interp import imu_between
from avio.data.sequence import asl_mav0, find_calibration, find_groundtruth, find_imu_noise
from avio.errors import DataError, GroundTruthError
from avio.geometry.so3_np import so3_exp, so3_log

EUROC_T_BC = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])
EUROC_INTRINSICS = np.array([458.654, 457.296, 367.215, 248.375])
EUROC_SIZE = np.array([752.0, 480.0])
IMU_RATE_HZ = 200.0


@dataclass(frozen=True)
class WindowPreset:
    """Size of a window: keyframes, patches per keyframe, targets per patch."""

    n_frames: int
    patches_per_frame: int
    n_targets: int


PRESETS = {
    "full": WindowPreset(10, 96, 13),  # 13 nearest frames in time, i.e. all 9 others here
    "cpu": WindowPreset(10, 48, 8),
    "tiny": WindowPreset(4, 6, 3),
}


class SmoothTrajectory:
    """p(t), v(t), a(t) sums of sines and R(t) = R0 Exp(sinusoidal angles), body x looking +x.

    The per-axis amplitudes, frequencies (rad/s) and phases are given; :meth:`random` draws the
    gentle motion of the synthetic windows (the tests draw more exciting ones).
    """

    def __init__(self, amp: np.ndarray, freq: np.ndarray, phase: np.ndarray,
                 rot_amp: np.ndarray, rot_freq: np.ndarray, rot_phase: np.ndarray,
                 R0: np.ndarray | None = None) -> None:
        self.amp, self.freq, self.phase = amp, freq, phase
        self.rot_amp, self.rot_freq, self.rot_phase = rot_amp, rot_freq, rot_phase
        self.R0 = np.eye(3) if R0 is None else R0

    @classmethod
    def random(cls, rng: np.random.Generator) -> SmoothTrajectory:
        """Positions within ~0.8 m, rotations within ~0.15 rad, periods of 6-16 s."""
        amp = rng.uniform(0.2, 0.8, 3) * np.array([0.5, 1.0, 0.4])
        freq, phase = rng.uniform(0.4, 1.0, 3), rng.uniform(0, 2 * np.pi, 3)
        rot_amp, rot_freq = rng.uniform(0.05, 0.15, 3), rng.uniform(0.3, 0.9, 3)
        return cls(amp, freq, phase, rot_amp, rot_freq, rng.uniform(0, 2 * np.pi, 3))

    def position(self, t: np.ndarray) -> np.ndarray:
        """World position (N, 3)."""
        return self.amp * np.sin(self.freq * t[:, None] + self.phase)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """World velocity (N, 3)."""
        return self.amp * self.freq * np.cos(self.freq * t[:, None] + self.phase)

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """World acceleration (N, 3)."""
        return -self.amp * self.freq**2 * np.sin(self.freq * t[:, None] + self.phase)

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """R_wb (N, 3, 3)."""
        return self.R0 @ so3_exp(self.rot_amp * np.sin(self.rot_freq * t[:, None]
                                                       + self.rot_phase))

    def gyro(self, t: np.ndarray, h: float = 1e-5) -> np.ndarray:
        """Body angular rate (N, 3) by a central difference of the rotation (error ~ h^2)."""
        Ra, Rb = self.rotation(t - h / 2), self.rotation(t + h / 2)
        return so3_log(np.swapaxes(Ra, -1, -2) @ Rb) / h

    def specific_force(self, t: np.ndarray, gravity: float) -> np.ndarray:
        """Accelerometer reading without noise: R^T (a - g_w), g_w = (0, 0, -gravity)."""
        g = np.array([0.0, 0.0, -gravity])
        R = self.rotation(t)
        return (np.swapaxes(R, -1, -2) @ (self.acceleration(t) - g)[..., None])[..., 0]


def make_synthetic_window(
    seed: int | np.random.Generator = 0,
    preset: str | WindowPreset = "cpu",
    frame_spacing_s: float = 0.1,
    pixel_noise: float = 0.5,
    outlier_frac: float = 0.05,
    pose_noise: tuple[float, float] = (0.01, 0.03),
    depth_noise: float = 0.1,
    imu: ImuConfig | None = None,
) -> Window:
    """One window of ``preset`` size with noisy initial states; see the module docstring."""
    rng = np.random.default_rng(seed)
    p = PRESETS[preset] if isinstance(preset, str) else preset
    imu = imu or ImuConfig()
    K = p.n_frames
    traj = SmoothTrajectory.random(rng)
    t0 = rng.uniform(0, 20)
    t_kf = t0 + frame_spacing_s * np.arange(K)
    R_gt, t_gt, v_gt = traj.rotation(t_kf), traj.position(t_kf), traj.velocity(t_kf)
    ba_true = rng.normal(0, 0.05, 3)
    bg_true = rng.normal(0, 0.005, 3)

    # IMU: 200 Hz samples on each interval, midpoint values, white noise at the sensor rate.
    n_per = int(round(frame_spacing_s * IMU_RATE_HZ))
    dt = frame_spacing_s / n_per
    ts = t_kf[:-1, None] + dt * (np.arange(n_per)[None, :] + 0.5)
    acc = traj.specific_force(ts.ravel(), imu.noise.gravity).reshape(K - 1, n_per, 3) + ba_true
    gyro = traj.gyro(ts.ravel()).reshape(K - 1, n_per, 3) + bg_true
    acc += rng.normal(0, imu.noise.acc_noise_density / np.sqrt(dt), acc.shape)
    gyro += rng.normal(0, imu.noise.gyro_noise_density / np.sqrt(dt), gyro.shape)

    return window_from_states(
        rng, p, np.round(t_kf * 1e9).astype(np.int64), R_gt, t_gt, v_gt, acc, gyro,
        np.full((K - 1, n_per), dt), np.ones((K - 1, n_per), bool), ba_true, bg_true,
        EUROC_INTRINSICS, EUROC_SIZE, EUROC_T_BC, imu, pixel_noise, outlier_frac, pose_noise,
        depth_noise)


def window_from_states(
    rng: np.random.Generator, p: WindowPreset, t_ns: np.ndarray, R_gt: np.ndarray,
    t_gt: np.ndarray, v_gt: np.ndarray, acc: np.ndarray, gyro: np.ndarray, imu_dt: np.ndarray,
    imu_mask: np.ndarray, ba_true: np.ndarray, bg_true: np.ndarray, intrinsics: np.ndarray,
    image_size: np.ndarray, T_bc: np.ndarray, imu: ImuConfig, pixel_noise: float,
    outlier_frac: float, pose_noise: tuple[float, float], depth_noise: float,
) -> Window:
    """A window around true keyframe states and raw IMU: random scene, noisy edges and start."""
    K = t_ns.shape[0]
    # Patches: random pixels with random depths in every keyframe.
    W, H = image_size
    fx, fy, cx, cy = intrinsics
    P = K * p.patches_per_frame
    patch_frame = np.repeat(np.arange(K), p.patches_per_frame)
    patch_uv = np.stack([rng.uniform(20, W - 20, P), rng.uniform(20, H - 20, P)], -1)
    depth = rng.uniform(2.0, 10.0, P)
    inv_depth_gt = 1.0 / depth
    R_wc = R_gt @ T_bc[:3, :3]
    t_wc = (R_gt @ T_bc[:3, 3][:, None])[..., 0] + t_gt
    ray = np.stack([(patch_uv[:, 0] - cx) / fx, (patch_uv[:, 1] - cy) / fy, np.ones(P)], -1)
    X_w = (R_wc[patch_frame] @ (ray * depth[:, None])[..., None])[..., 0] + t_wc[patch_frame]

    # Edges to the n_targets keyframes nearest in time.
    edge_patch, edge_dst = [], []
    for k in range(P):
        i = patch_frame[k]
        others = np.array([j for j in range(K) if j != i])
        order = others[np.argsort(np.abs(others - i), kind="stable")][: p.n_targets]
        edge_patch += [k] * len(order)
        edge_dst += list(order)
    edge_patch, edge_dst = np.array(edge_patch), np.array(edge_dst)
    E = edge_patch.shape[0]
    X_c = (np.swapaxes(R_wc[edge_dst], -1, -2) @ (X_w[edge_patch] - t_wc[edge_dst])[..., None])
    X_c = X_c[..., 0]
    z = np.where(X_c[:, 2] > 1e-3, X_c[:, 2], 1.0)
    uv_true = np.stack([fx * X_c[:, 0] / z + cx, fy * X_c[:, 1] / z + cy], -1)
    target_uv = uv_true + rng.normal(0, pixel_noise, (E, 2))
    outlier = rng.random(E) < outlier_frac
    target_uv[outlier] += rng.uniform(-30, 30, (int(outlier.sum()), 2))
    weight = rng.uniform(0.3, 1.0, (E, 2))
    weight[outlier] = rng.uniform(0.0, 0.3, (int(outlier.sum()), 2))

    # Noisy initial states.
    rot_sigma, trans_sigma = pose_noise
    R0 = R_gt @ so3_exp(rng.normal(0, rot_sigma, (K, 3)))
    t0_ = t_gt + rng.normal(0, trans_sigma, (K, 3))
    v0 = v_gt + rng.normal(0, 0.05, (K, 3))
    bpa = np.tile(ba_true + rng.normal(0, 0.01, 3), (K, 1))
    bpg = np.tile(bg_true + rng.normal(0, 0.001, 3), (K, 1))
    inv0 = inv_depth_gt * (1 + depth_noise * rng.standard_normal(P)).clip(0.5, 1.5)
    window = Window(
        t_ns=np.asarray(t_ns, dtype=np.int64), R_wb=R0, t_wb=t0_, v_w=v0,
        bias_acc=bpa.copy(), bias_gyro=bpg.copy(), inv_depth=inv0, patch_uv=patch_uv,
        patch_frame=patch_frame, edge_patch=edge_patch, edge_dst=edge_dst,
        target_uv=target_uv, weight=weight, intrinsics=np.array(intrinsics, float),
        image_size=np.array(image_size, float), T_bc=np.array(T_bc, float), imu_acc=acc,
        imu_gyro=gyro, imu_dt=imu_dt, imu_mask=imu_mask,
        bias_pred_acc=bpa, bias_pred_gyro=bpg, imu=imu,
    )
    window.validate()
    return window


def ground_truth_of(seed: int, preset: str | WindowPreset = "cpu",
                    frame_spacing_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """True keyframe poses (R_wb, t_wb) of ``make_synthetic_window(seed, preset, ...)``."""
    rng = np.random.default_rng(seed)
    p = PRESETS[preset] if isinstance(preset, str) else preset
    traj = SmoothTrajectory.random(rng)
    t_kf = rng.uniform(0, 20) + frame_spacing_s * np.arange(p.n_frames)
    return traj.rotation(t_kf), traj.position(t_kf)


def windows_from_sequence(
    root: str | Path, n_windows: int, preset: str | WindowPreset = "cpu", seed: int = 0,
    frames_per_keyframe: int = 2, pixel_noise: float = 0.5, outlier_frac: float = 0.05,
) -> list[Window]:
    """Windows along a recorded ASL sequence: its ground-truth keyframe states, its raw IMU and
    calibration (T_bc, intrinsics, IMU noise), with a random scene of 3-D points (EuRoC has no
    depth) seen from the true camera poses, noisy edges and a perturbed start.

    Keyframes are every ``frames_per_keyframe`` camera frames; the windows are spread evenly
    over the part of the sequence covered by ground truth and IMU.
    """
    root = Path(root)
    mav0 = asl_mav0(root)
    calib_path = find_calibration(root)
    calib = read_camera_calibration(calib_path)
    gt_path = find_groundtruth(mav0)
    if gt_path is None:
        raise GroundTruthError(mav0, "no ground truth: windows need true states")
    gt = read_groundtruth(gt_path)
    imu_samples = read_imu_csv(mav0 / "imu0" / "data.csv")
    noise_path = find_imu_noise(mav0, calib_path)
    noise = read_imu_noise(noise_path) if noise_path is not None else None
    imu_cfg = ImuConfig() if noise is None else ImuConfig(noise=noise)
    cam_csv = mav0 / "cam0" / "data.csv"
    cam_t = np.loadtxt(cam_csv, delimiter=",", comments="#", usecols=0, dtype=np.int64, ndmin=1)
    lo = max(gt.t_ns[0], imu_samples.t_ns[0])
    hi = min(gt.t_ns[-1], imu_samples.t_ns[-1])
    kf_t = cam_t[(cam_t >= lo) & (cam_t <= hi)][::frames_per_keyframe]
    p = PRESETS[preset] if isinstance(preset, str) else preset
    K = p.n_frames
    if kf_t.size < K:
        raise DataError(root, f"only {kf_t.size} keyframes inside ground truth and IMU, "
                              f"a window needs {K}")
    starts = np.linspace(0, kf_t.size - K, n_windows).round().astype(int)
    rng = np.random.default_rng(seed)
    v_all = gt.v_w if gt.v_w is not None else np.gradient(gt.p_wb, gt.t_ns * 1e-9, axis=0)
    K_cam = np.array([calib.fx, calib.fy, calib.cx, calib.cy])
    size = np.array([calib.width, calib.height], float)
    out = []
    for s0 in starts:
        t_kf = kf_t[s0:s0 + K]
        idx = np.clip(np.searchsorted(gt.t_ns, t_kf), 0, len(gt) - 1)
        intervals = [imu_between(imu_samples, int(a), int(b))
                     for a, b in zip(t_kf[:-1], t_kf[1:], strict=True)]
        n = max(len(iv) - 1 for iv in intervals)
        acc = np.zeros((K - 1, n, 3))
        gyro = np.zeros((K - 1, n, 3))
        dt = np.ones((K - 1, n))
        mask = np.zeros((K - 1, n), bool)
        for i, iv in enumerate(intervals):
            m = len(iv) - 1
            acc[i, :m], gyro[i, :m] = iv.acc[:m], iv.gyro[:m]
            dt[i, :m] = np.diff(iv.t_ns) * 1e-9
            mask[i, :m] = True
        ba = gt.ba[idx[0]] if gt.ba is not None else np.zeros(3)
        bg = gt.bg[idx[0]] if gt.bg is not None else np.zeros(3)
        out.append(window_from_states(
            rng, p, t_kf, gt.R_wb[idx], gt.p_wb[idx], v_all[idx], acc, gyro, dt, mask,
            ba, bg, K_cam, size, calib.T_bc, imu_cfg, pixel_noise, outlier_frac,
            (0.01, 0.03), 0.1))
    return out
