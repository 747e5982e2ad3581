"""Smoothing of the frames before the window at a dynamic initialisation (vio.init_smoothing):
with exact IMU and the true anchor state it recovers poses that the visual bootstrap got wrong."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.imu_interp import imu_between
from avio.data.types import ImuNoise, ImuSamples
from avio.errors import ConfigError
from avio.eval.synthetic_windows import SmoothTrajectory
from avio.geometry.so3_np import so3_exp
from avio.vio.init_smoothing import SmoothingConfig, smooth_before_anchor

IMU_DT_NS = 5_000_000  # 200 Hz
FRAME_STEP = 10  # IMU samples between frames: 20 Hz


def _case(seed: int, n_frames: int = 25) -> dict:
    """Truth of a smooth motion, its noise-free 200 Hz IMU (midpoint values) and frames."""
    rng = np.random.default_rng(seed)
    tr = SmoothTrajectory(rng.uniform(0.3, 0.6, 3), rng.uniform(1.5, 2.5, 3),
                          rng.uniform(0, 2 * np.pi, 3), rng.uniform(0.1, 0.3, 3),
                          rng.uniform(0.8, 1.5, 3), rng.uniform(0, 2 * np.pi, 3),
                          so3_exp(rng.normal(0, 1.0, 3)))
    n_imu = FRAME_STEP * n_frames + 1
    t_ns = np.arange(n_imu, dtype=np.int64) * IMU_DT_NS
    t0 = rng.uniform(0, 10)
    mid = t0 + (t_ns + IMU_DT_NS / 2) * 1e-9
    stream = ImuSamples(t_ns, tr.gyro(mid), tr.specific_force(mid, 9.81))
    ft = t_ns[::FRAME_STEP][: n_frames + 1]
    tf = t0 + ft * 1e-9
    R, p, v = tr.rotation(tf), tr.position(tf), tr.velocity(tf)
    imu = [imu_between(stream, int(a), int(b)) for a, b in zip(ft[:-1], ft[1:], strict=True)]
    return {"t": ft, "R": R, "p": p, "v": v, "imu": imu}


@settings(max_examples=5)
@given(seed=st.integers(0, 10_000))
def test_smoothing_recovers_the_true_poses_from_a_drifted_bootstrap(seed: int) -> None:
    c = _case(seed)
    n = len(c["t"]) - 1  # the last frame is the anchor
    rng = np.random.default_rng(seed + 1)
    # a bootstrap that drifted: positions off by a growing error back from the anchor
    drift = np.linspace(1.0, 0.0, n)[:, None] * rng.normal(0, 0.15, 3)
    bad = [(c["R"][k] @ so3_exp(rng.normal(0, 0.005, 3)), c["p"][k] + drift[k])
           for k in range(n)]
    out = smooth_before_anchor(c["t"][:n], bad, c["imu"], (c["R"][n], c["p"][n]), c["v"][n],
                               (np.zeros(3), np.zeros(3)), ImuNoise())
    err_before = np.linalg.norm([b[1] - c["p"][k] for k, b in enumerate(bad)], axis=1)
    err_after = np.linalg.norm([o[1] - c["p"][k] for k, o in enumerate(out)], axis=1)
    # exact IMU beats the drifted poses (the shared bias, free about the anchor's, takes a little
    # of the visual drift)
    assert err_after.max() < 0.3 * err_before.max() and err_before.max() > 0.02
    rot = [np.linalg.norm(o[0] - c["R"][k]) for k, o in enumerate(out)]
    assert max(rot) < 0.01


@settings(max_examples=5)
@given(seed=st.integers(0, 10_000))
def test_frames_without_a_visual_pose_are_posed_from_the_imu(seed: int) -> None:
    """The first frames come from a broken bootstrap (a restarted one's predecessor: mirrored,
    off in scale): flagged as no visual pose, they get the IMU's poses back from the first
    good frame, and the good frames stay as the IMU and their visual poses agree."""
    c = _case(seed)
    n = len(c["t"]) - 1
    k0 = 12  # frames 0 .. k0-1 are the broken bootstrap's
    broken = [(c["R"][k], -3.0 * c["p"][k]) for k in range(k0)]
    good = [(c["R"][k], c["p"][k]) for k in range(k0, n)]
    visual = [k >= k0 for k in range(n)]
    out = smooth_before_anchor(c["t"][:n], broken + good, c["imu"], (c["R"][n], c["p"][n]),
                               c["v"][n], (np.zeros(3), np.zeros(3)), ImuNoise(), visual=visual)
    err = np.linalg.norm([o[1] - c["p"][k] for k, o in enumerate(out)], axis=1)
    off = np.linalg.norm([b[1] - c["p"][k] for k, b in enumerate(broken)], axis=1)
    # as close as the IMU integrates this motion: its midpoint samples, chained back from the
    # anchor alone, are up to ~8 mm off over these 1.25 s
    assert err.max() < 0.01 < 0.1 < off.max(), (err.max(), off.max())
    with pytest.raises(ValueError, match="visual flags"):
        smooth_before_anchor(c["t"][:n], broken + good, c["imu"], (c["R"][n], c["p"][n]),
                             c["v"][n], (np.zeros(3), np.zeros(3)), ImuNoise(),
                             visual=visual[1:])


def test_nothing_before_the_anchor_is_nothing_to_do() -> None:
    c = _case(0, n_frames=1)
    assert smooth_before_anchor(c["t"][:0], [], [], (c["R"][0], c["p"][0]), c["v"][0],
                                (np.zeros(3), np.zeros(3)), ImuNoise()) == []


def test_mismatched_inputs_and_bad_sigmas_are_refused() -> None:
    c = _case(0, n_frames=3)
    poses = [(c["R"][k], c["p"][k]) for k in range(3)]
    with pytest.raises(ValueError, match="IMU intervals"):
        smooth_before_anchor(c["t"][:3], poses, c["imu"][:2], (c["R"][3], c["p"][3]),
                             c["v"][3], (np.zeros(3), np.zeros(3)), ImuNoise())
    with pytest.raises(ConfigError):
        SmoothingConfig(rel_trans_sigma_m=0.0)
