"""How well a bias model explains real IMU: preintegration residuals against ground-truth states.

``evaluate_bias_models`` (``scripts/imu_eval.py``) scores the zero, constant, online-learned and
dataset biases on one sequence.

Keyframes are ground-truth samples spaced by a fixed interval (0.1 s by default); each interval's
IMU is cut with ``imu_between``. Velocities come from the 17-column ground truth, or, where only
poses exist, from a Savitzky-Golay derivative of the positions (cubic, 0.05 s window, said so in
``KeyframeStates.velocity_source``). Ground-truth glitches (position steps: a second difference
above ``max_gt_accel``, physically impossible for the platform) invalidate the intervals they
touch, decided from the ground truth alone, the same for every model. Also checks the torch
preintegration against GTSAM.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
import torch
from scipy.signal import savgol_filter

from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.data.imu_interp import imu_between
from avio.data.types import GroundTruth, ImuNoise, ImuSamples
from avio.errors import EvaluationError
from avio.factors.imu import pim_from_samples
from avio.geometry import so3
from avio.imu.preintegration import Preintegration, intervals_from_samples, preintegrate
from avio.imu.residuals import imu_residual, residual_covariance
from avio.learning.bias_net import BiasNet, BiasNormalization
from avio.learning.imu_loss import OnlineBiasLearner, run_online


@dataclass
class KeyframeStates:
    """Ground-truth body states at keyframe times, and the IMU interval that follows each."""

    t_ns: np.ndarray  # (K,)
    R: np.ndarray  # (K, 3, 3)
    p: np.ndarray  # (K, 3)
    v: np.ndarray  # (K, 3)
    ba: np.ndarray | None  # (K, 3) dataset's estimate, 17-column ground truth only
    bg: np.ndarray | None
    velocity_source: str  # "ground truth" or "Savitzky-Golay derivative of positions"
    intervals: list[ImuSamples]  # K - 1 intervals [t_k, t_{k+1}]
    valid: np.ndarray | None = None  # (K - 1,) False where the ground truth has a glitch

    def __post_init__(self) -> None:
        if self.valid is None:
            self.valid = np.ones(len(self.intervals), dtype=bool)

    def __len__(self) -> int:
        return len(self.intervals)

    def pairs(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, ...]:
        """(R_i, p_i, v_i, R_j, p_j, v_j) tensors for the K - 1 intervals."""
        t = [torch.as_tensor(x, dtype=dtype) for x in (self.R, self.p, self.v)]
        return t[0][:-1], t[1][:-1], t[2][:-1], t[0][1:], t[1][1:], t[2][1:]


def keyframe_states(
    gt: GroundTruth, imu: ImuSamples, interval_s: float = 0.1, window_s: float = 0.05,
    start_s: float = 0.0, duration_s: float | None = None, max_gt_accel: float = 50.0,
) -> KeyframeStates:
    """Keyframes every ``interval_s`` on the ground-truth grid, inside the IMU's time span."""
    dt_gt = float(np.median(np.diff(gt.t_ns))) * 1e-9
    glitch_t = gt_glitch_times(gt, max_gt_accel)
    if gt.v_w is not None:
        v, source = gt.v_w, "ground truth"
    else:
        n = max(5, int(round(window_s / dt_gt)) | 1)
        v = savgol_filter(gt.p_wb, n, 3, deriv=1, delta=dt_gt, axis=0)
        source = f"Savitzky-Golay derivative of positions ({n} samples, cubic)"
    step = max(1, int(round(interval_s / dt_gt)))
    t0 = max(int(gt.t_ns[0]), int(imu.t_ns[0])) + int(start_s * 1e9)
    t1 = min(int(gt.t_ns[-1]), int(imu.t_ns[-1]))
    if duration_s is not None:
        t1 = min(t1, t0 + int(duration_s * 1e9))
    idx = np.nonzero((gt.t_ns >= t0) & (gt.t_ns <= t1))[0][::step]
    if idx.size < 2:
        raise EvaluationError("fewer than two keyframes overlap the IMU and the ground truth")
    # Drop keyframe pairs across ground-truth gaps (longer than 1.5 intervals).
    gaps = np.diff(gt.t_ns[idx]) > 1.5 * interval_s * 1e9
    if gaps.any():
        idx = idx[: int(np.argmax(gaps)) + 1]
    t = gt.t_ns[idx]
    intervals = [imu_between(imu, int(a), int(b)) for a, b in zip(t[:-1], t[1:], strict=True)]
    # An interval is spoilt by a glitch inside it, or within the velocity window around it.
    margin = int((window_s if gt.v_w is None else 0.0) * 1e9) + int(2 * dt_gt * 1e9)
    lo = np.searchsorted(glitch_t, t[:-1] - margin, side="left")
    hi = np.searchsorted(glitch_t, t[1:] + margin, side="right")
    return KeyframeStates(
        t_ns=t, R=gt.R_wb[idx], p=gt.p_wb[idx], v=np.asarray(v)[idx],
        ba=None if gt.ba is None else gt.ba[idx], bg=None if gt.bg is None else gt.bg[idx],
        velocity_source=source, intervals=intervals, valid=hi == lo,
    )


def gt_glitch_times(gt: GroundTruth, max_accel: float = 50.0) -> np.ndarray:
    """Times (ns) of ground-truth samples whose position second difference exceeds
    ``max_accel`` m/s^2: steps in the reference, not motion (a MAV stays far below it)."""
    if len(gt) < 3:
        return np.zeros(0, dtype=np.int64)
    t = gt.t_ns.astype(np.float64) * 1e-9
    d1 = np.diff(gt.p_wb, axis=0) / np.diff(t)[:, None]
    acc = np.linalg.norm(np.diff(d1, axis=0), axis=1) / (0.5 * (t[2:] - t[:-2]))
    return gt.t_ns[1:-1][acc > max_accel]


def preintegrate_keyframes(
    kf: KeyframeStates, bias_acc: np.ndarray | torch.Tensor, bias_gyro: np.ndarray | torch.Tensor,
    params: ImuNoise, dtype: torch.dtype = torch.float64,
) -> Preintegration:
    """All intervals preintegrated at once, at per-interval biases (K-1, 3)."""
    acc, gyro, dt, mask = intervals_from_samples(kf.intervals, dtype=dtype)
    ba = torch.as_tensor(bias_acc, dtype=dtype).reshape(-1, 3).expand(len(kf), 3)
    bg = torch.as_tensor(bias_gyro, dtype=dtype).reshape(-1, 3).expand(len(kf), 3)
    return preintegrate(acc, gyro, dt, ba, bg, params, mask=mask)


def residuals_at(
    kf: KeyframeStates, bias_acc: np.ndarray, bias_gyro: np.ndarray, params: ImuNoise
) -> torch.Tensor:
    """(K-1, 9) residuals [rot, pos, vel] of every interval preintegrated at the given biases."""
    pre = preintegrate_keyframes(kf, bias_acc, bias_gyro, params)
    return imu_residual(*kf.pairs(), pre, pre.bias_acc, pre.bias_gyro, params.gravity_vector)


def rms(residuals: torch.Tensor, valid: np.ndarray | None = None) -> dict[str, float]:
    """RMS norms of the rotation, velocity and position residual blocks (valid rows only)."""
    if valid is not None:
        residuals = residuals[torch.as_tensor(valid)]

    def f(x: torch.Tensor) -> float:
        return float(torch.sqrt((x * x).sum(-1).mean()))

    return {"rms_rot_rad": f(residuals[:, 0:3]), "rms_vel_mps": f(residuals[:, 6:9]),
            "rms_pos_m": f(residuals[:, 3:6])}


def constant_bias_fit(
    kf: KeyframeStates, params: ImuNoise, first_s: float = 10.0, iterations: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """One constant bias from the first ``first_s`` seconds: Gauss-Newton on whitened residuals.

    Uses the ground-truth states of those seconds only (the residuals are linear in the bias to
    first order; the covariance whitening is GTSAM's, so it is the ImuFactor's MLE).
    """
    n = max(1, int(np.searchsorted(kf.t_ns, kf.t_ns[0] + int(first_s * 1e9))))
    keep = np.nonzero(kf.valid[:n])[0]
    if keep.size == 0:
        raise EvaluationError(f"no valid interval in the first {first_s} s to fit a constant bias")
    sub = KeyframeStates(kf.t_ns[: n + 1], kf.R[: n + 1], kf.p[: n + 1], kf.v[: n + 1], None,
                         None, kf.velocity_source, kf.intervals[:n])
    sub = _select(sub, keep)
    b = torch.zeros(6, dtype=torch.float64)
    pairs = sub.pairs()
    for _ in range(iterations):
        pre = preintegrate_keyframes(sub, b[:3].numpy(), b[3:].numpy(), params)
        L = torch.linalg.cholesky(residual_covariance(pre))

        def whitened(x: torch.Tensor, pre=pre, L=L) -> torch.Tensor:  # noqa: ANN001
            r = imu_residual(*pairs, pre, x[:3].expand(len(sub), 3), x[3:].expand(len(sub), 3),
                             params.gravity_vector)
            return torch.linalg.solve_triangular(L, r[..., None], upper=False)[..., 0].reshape(-1)

        r0 = whitened(b)
        J = torch.autograd.functional.jacobian(whitened, b)
        b = b - torch.linalg.lstsq(J, r0[:, None]).solution[:, 0]
    return b[:3].numpy().copy(), b[3:].numpy().copy()


def _select(kf: KeyframeStates, keep: np.ndarray) -> KeyframeStates:
    """The intervals ``keep`` as a KeyframeStates of disjoint pairs (states 2m, 2m + 1)."""
    pairs = np.stack([keep, keep + 1], 1).reshape(-1)
    return _PairStates(kf.t_ns[pairs], kf.R[pairs], kf.p[pairs], kf.v[pairs], None, None,
                       kf.velocity_source, [kf.intervals[i] for i in keep])


class _PairStates(KeyframeStates):
    """KeyframeStates whose interval m runs from state 2m to state 2m + 1 (not consecutive)."""

    def pairs(self, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, ...]:
        t = [torch.as_tensor(x, dtype=dtype) for x in (self.R, self.p, self.v)]
        return t[0][0::2], t[1][0::2], t[2][0::2], t[0][1::2], t[1][1::2], t[2][1::2]


def max_abs_diff_vs_gtsam(
    kf: KeyframeStates, params: ImuNoise, n_intervals: int = 20, seed: int = 0
) -> dict[str, float]:
    """Largest differences torch vs ``gtsam.PreintegratedImuMeasurements`` on real intervals.

    Intervals of 1 to 40 samples (cut from the keyframe intervals, extended into the next one
    where needed) at random biases; the covariance difference is relative to its largest entry.
    """
    rng = np.random.default_rng(seed)
    samples = []
    for i in rng.choice(len(kf) - 2, size=min(n_intervals, len(kf) - 2), replace=False):
        joined = ImuSamples(*(np.concatenate([a, b[1:]]) for a, b in zip(
            (kf.intervals[i].t_ns, kf.intervals[i].gyro, kf.intervals[i].acc),
            (kf.intervals[i + 1].t_ns, kf.intervals[i + 1].gyro, kf.intervals[i + 1].acc),
            strict=True)))
        n = int(rng.integers(1, min(40, len(joined) - 1) + 1))
        samples.append(joined.slice(0, n + 1))
    B = len(samples)
    ba, bg = rng.normal(size=(B, 3)) * 0.1, rng.normal(size=(B, 3)) * 0.01
    acc, gyro, dt, mask = intervals_from_samples(samples)
    pre = preintegrate(acc, gyro, dt, torch.tensor(ba), torch.tensor(bg), params, mask=mask)
    out = {"rot": 0.0, "pos": 0.0, "vel": 0.0, "H_bias": 0.0, "cov_rel": 0.0}
    for i, s in enumerate(samples):
        pim = pim_from_samples(s, ba[i], bg[i], params)
        out["rot"] = max(out["rot"], float(np.abs(pre.dR[i].numpy()
                                                  - pim.deltaRij().matrix()).max()))
        out["pos"] = max(out["pos"], float(np.abs(pre.dp[i].numpy() - pim.deltaPij()).max()))
        out["vel"] = max(out["vel"], float(np.abs(pre.dv[i].numpy() - pim.deltaVij()).max()))
        H = _gtsam_bias_jacobians(pim)
        ours = torch.cat([pre.H_bias_acc[i], pre.H_bias_gyro[i]], -1).numpy()
        out["H_bias"] = max(out["H_bias"], float(np.abs(ours - H).max()))
        C = pim.preintMeasCov()
        out["cov_rel"] = max(out["cov_rel"],
                             float(np.abs(pre.cov[i].numpy() - C).max() / np.abs(C).max()))
    return out


def _gtsam_bias_jacobians(pim: gtsam.PreintegratedImuMeasurements) -> np.ndarray:
    """(9, 6) d[theta, p, v]/d[ba, bg] of a gtsam pim (its H_bias* are not bound in Python).

    At the identity state ``predict`` is ``retract(I, xi)`` with xi affine in the bias, and its
    bias Jacobian is diag(Jr(theta), R^T, R^T) times the one wanted: undo that map.
    """
    H1, H2 = np.zeros((9, 9), order="F"), np.zeros((9, 6), order="F")
    pim.predict(gtsam.NavState(), pim.biasHat(), H1, H2)
    theta = torch.as_tensor(pim.preintegrated()[:3])
    R = pim.deltaRij().matrix()
    M = np.zeros((9, 9))
    M[:3, :3] = np.linalg.inv(so3.right_jacobian(theta).numpy())
    M[3:6, 3:6] = R
    M[6:9, 6:9] = R
    return M @ H2


def time_preintegration(
    params: ImuNoise, n_intervals: int = 10, n_samples: int = 10, repeats: int = 20,
    dtype: torch.dtype = torch.float32,
) -> float:
    """Median seconds of one forward + backward preintegration of a window (sum of outputs)."""
    rng = np.random.default_rng(0)
    acc = torch.tensor(rng.normal(size=(n_intervals, n_samples, 3)) + [9.81, 0, 0], dtype=dtype)
    gyro = torch.tensor(rng.normal(size=(n_intervals, n_samples, 3)) * 0.3, dtype=dtype)
    dt = torch.full((n_intervals, n_samples), 0.005, dtype=dtype)
    times = []
    for _ in range(repeats):
        ba = torch.zeros(n_intervals, 3, dtype=dtype, requires_grad=True)
        bg = torch.zeros(n_intervals, 3, dtype=dtype, requires_grad=True)
        t0 = time.perf_counter()
        pre = preintegrate(acc, gyro, dt, ba, bg, params)
        (pre.dR.sum() + pre.dp.sum() + pre.dv.sum() + pre.cov.sum()).backward()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def evaluate_bias_models(
    seq_dir: str | Path, interval_s: float = 0.1, const_seconds: float = 10.0, lr: float = 1e-4,
    hidden: int = 64, seed: int = 0, duration_s: float | None = None, recursive: bool = True,
    progress: bool = False,
) -> dict:
    """Residual RMS of each bias model on one ASL sequence with ground truth (``mav0/...``).

    Models: ``zero``; ``constant`` (fitted on the first ``const_seconds``); ``learned`` (the
    predictor learning online in one pass, its previous-bias input held at the constant
    estimate, the initialiser's output, since no VIBA runs here); ``learned_recursive`` (the
    same, fed back its own previous prediction); ``oracle`` (dataset bias, 17-column only).
    """
    seq_dir = Path(seq_dir)
    mav = seq_dir / "mav0"
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    params = read_imu_noise(mav / "imu0" / "sensor.yaml")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    kf = keyframe_states(gt, imu, interval_s=interval_s, duration_s=duration_s)
    z = np.zeros(3)
    out: dict = {"n_intervals": len(kf), "n_valid": int(kf.valid.sum()),
                 "velocity_source": kf.velocity_source,
                 "duration_s": float((kf.t_ns[-1] - kf.t_ns[0]) * 1e-9)}
    out["max_abs_diff_vs_gtsam"] = max_abs_diff_vs_gtsam(kf, params)
    valid = kf.valid
    models = {"zero": rms(residuals_at(kf, z, z, params), valid)}
    ca, cg = constant_bias_fit(kf, params, first_s=const_seconds)
    out["constant_bias"] = {"acc": ca.tolist(), "gyro": cg.tolist()}
    models["constant"] = rms(residuals_at(kf, ca, cg, params), valid)
    acc, gyro, dt, mask = intervals_from_samples(kf.intervals)
    states = kf.pairs()
    variants = [("learned", False)] + ([("learned_recursive", True)] if recursive else [])
    for name, feedback in variants:
        torch.manual_seed(seed)
        net = BiasNet(hidden, BiasNormalization.from_samples(imu))
        learner = OnlineBiasLearner(net, params, lr=lr)
        t0 = time.perf_counter()
        ba, bg, losses = run_online(learner, acc, gyro, dt, mask, states, torch.as_tensor(ca),
                                    torch.as_tensor(cg), feedback=feedback, progress=progress,
                                    learn_mask=valid)
        step_s = (time.perf_counter() - t0) / len(kf)
        models[name] = rms(residuals_at(kf, ba.double().numpy(), bg.double().numpy(), params),
                           valid)
        models[name]["step_ms"] = 1e3 * step_s
        models[name]["final_bias"] = {"acc": ba[-1].tolist(), "gyro": bg[-1].tolist()}
    if kf.ba is not None:
        models["oracle"] = rms(residuals_at(kf, kf.ba[:-1], kf.bg[:-1], params), valid)
    out["models"] = models
    return out
