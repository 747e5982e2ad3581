"""Poses of the frames that left the window before a dynamic initialisation, refined with the IMU.

At the visual-inertial alignment only the window's keyframes are then refined by VIBA; the
frames before them keep the visual bootstrap's poses mapped into the metric world, with the
bootstrap's start-up errors (depths still converging over its first metres). This smooths
them once, at the initialisation: one pose and velocity per frame, one shared bias, an
ImuFactor between consecutive frames, the aligned poses as relative-pose factors between
consecutive frames, and the oldest window keyframe's solved state (pose, velocity, bias) as
the anchor; Levenberg-Marquardt in GTSAM.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.factors.imu import imu_factor, pim_from_samples


@dataclass(frozen=True)
class SmoothingConfig:
    """Sigmas of the smoothing (the IMU's own come from its noise densities)."""

    rel_rot_sigma_rad: float = 0.01  # relative rotation of consecutive aligned visual poses
    rel_trans_sigma_m: float = 0.02  # relative translation of consecutive aligned visual poses
    anchor_sigma: float = 1e-4  # the anchor keyframe's pose and velocity: held
    bias_acc_sigma: float = 0.05  # the shared bias about the anchor's solved bias
    bias_gyro_sigma: float = 0.005
    iterations: int = 20

    def __post_init__(self) -> None:
        sig = (self.rel_rot_sigma_rad, self.rel_trans_sigma_m, self.anchor_sigma,
               self.bias_acc_sigma, self.bias_gyro_sigma)
        if min(sig) <= 0 or self.iterations < 1:
            raise ConfigError(f"init smoothing: sigmas must be > 0 and iterations >= 1, got "
                              f"{self}")


Pose = tuple[np.ndarray, np.ndarray]  # (R_wb (3, 3), p_wb (3,))


def _pose3(R: np.ndarray, p: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(np.asarray(R, dtype=np.float64)),
                       np.asarray(p, dtype=np.float64))


def smooth_before_anchor(t_ns: np.ndarray, poses: list[Pose], imu: list[ImuSamples],
                         anchor: Pose, anchor_v: np.ndarray,
                         bias: tuple[np.ndarray, np.ndarray], noise: ImuNoise,
                         config: SmoothingConfig | None = None,
                         visual: list[bool] | None = None) -> list[Pose]:
    """Refined poses of the frames at ``t_ns`` (N, increasing, all before the anchor), given
    their current ``poses``, ``imu[k]`` from frame k to frame k+1 (frame N is the anchor,
    so N intervals), the anchor's pose and velocity and the bias (acc, gyro) it was solved
    with. ``visual[k]`` False: frame k's pose is no visual estimate (a restarted bootstrap's
    predecessor), so no relative-pose factor leaves it and it starts from the IMU's
    prediction back from frame k+1. Returns N poses in the order given."""
    cfg = config or SmoothingConfig()
    n = len(poses)
    if n == 0:
        return []
    if len(t_ns) != n or len(imu) != n:
        raise ValueError(f"{n} poses need {n} times and {n} IMU intervals, got "
                         f"{len(t_ns)} and {len(imu)}")
    if visual is not None and len(visual) != n:
        raise ValueError(f"{n} poses need {n} visual flags, got {len(visual)}")
    X, V, B = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.V, gtsam.symbol_shorthand.B
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    ba, bg = (np.asarray(b, dtype=np.float64) for b in bias)
    pims = [pim_from_samples(samples, ba, bg, noise) for samples in imu]
    if visual is not None and not all(visual):
        poses = _predicted_back(t_ns, list(poses), pims, anchor, anchor_v, noise.gravity,
                                visual)
    all_poses = [*poses, anchor]
    rel = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[cfg.rel_rot_sigma_rad] * 3,
                                                 [cfg.rel_trans_sigma_m] * 3])
    for k, (R, p) in enumerate(all_poses):
        values.insert(X(k), _pose3(R, p))
    for k in range(n):  # initial velocities: finite differences, the anchor's for the last
        if k + 1 < n:
            dt = (int(t_ns[k + 1]) - int(t_ns[k])) * 1e-9
            v0 = (np.asarray(poses[k + 1][1]) - np.asarray(poses[k][1])) / dt
        else:
            v0 = anchor_v
        values.insert(V(k), np.asarray(v0, dtype=np.float64))
    values.insert(V(n), np.asarray(anchor_v, dtype=np.float64))
    values.insert(B(0), gtsam.imuBias.ConstantBias(ba, bg))
    for k in range(n):
        graph.add(imu_factor(X(k), V(k), X(k + 1), V(k + 1), B(0), pims[k]))
        if visual is None or visual[k]:
            between = _pose3(*all_poses[k]).between(_pose3(*all_poses[k + 1]))
            graph.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), between, rel))
    held = gtsam.noiseModel.Isotropic.Sigma(6, cfg.anchor_sigma)
    graph.add(gtsam.PriorFactorPose3(X(n), _pose3(*anchor), held))
    graph.add(gtsam.PriorFactorVector(V(n), np.asarray(anchor_v, dtype=np.float64),
                                      gtsam.noiseModel.Isotropic.Sigma(3, cfg.anchor_sigma)))
    bias_noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[[cfg.bias_acc_sigma] * 3,
                                                        [cfg.bias_gyro_sigma] * 3])
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(ba, bg),
                                            bias_noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.iterations)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = []
    for k in range(n):
        pose = result.atPose3(X(k))
        out.append((np.array(pose.rotation().matrix()),  # copies: gtsam's are read-only
                    np.array(pose.translation(), dtype=np.float64)))
    return out


def _predicted_back(t_ns: np.ndarray, poses: list[Pose], pims: list, anchor: Pose,
                    anchor_v: np.ndarray, gravity: float, visual: list[bool]) -> list[Pose]:
    """``poses`` with each frame k whose ``visual[k]`` is False replaced by the IMU's
    prediction back from frame k+1 through ``pims[k]``: the smoothing's starting point there.
    Frame k+1's velocity is the one predicted with it, else the finite difference to frame
    k+2, else (frame k+1 is the anchor or the last frame before it) the anchor's."""
    n = len(poses)
    out = list(poses)
    g = np.array([0.0, 0.0, -gravity])
    v_back = None  # the predicted velocity of frame k+1 when it was predicted too
    for k in range(n - 1, -1, -1):
        if visual[k]:
            v_back = None
            continue
        R_j, p_j = (out[k + 1] if k + 1 < n else anchor)
        if v_back is not None:
            v_j = v_back
        elif k + 2 < n:
            v_j = (np.asarray(out[k + 2][1]) - np.asarray(p_j)) / (
                (int(t_ns[k + 2]) - int(t_ns[k + 1])) * 1e-9)
        else:
            v_j = np.asarray(anchor_v, dtype=np.float64)
        pim = pims[k]
        dt = pim.deltaTij()
        R_i = np.asarray(R_j) @ np.asarray(pim.deltaRij().matrix()).T
        v_i = v_j - g * dt - R_i @ np.asarray(pim.deltaVij())
        p_i = np.asarray(p_j) - v_i * dt - 0.5 * g * dt * dt - R_i @ np.asarray(pim.deltaPij())
        out[k] = (R_i, p_i)
        v_back = v_i
    return out
