"""Ground-truth trajectories for the evaluation tests, and copies moved by known transforms."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from avio.eval.trajectory import Trajectory


def spiral(n: int = 400) -> Trajectory:
    """A 20 s, 3-D, non-degenerate ground truth at 20 Hz."""
    t = np.arange(n, dtype=np.int64) * 50_000_000 + 1_000_000_000_000
    s = np.linspace(0, 4 * np.pi, n)
    p = np.stack([3 * np.cos(s), 2 * np.sin(s), 0.3 * s + 0.2 * np.sin(3 * s)], 1)
    R = Rotation.from_rotvec(np.stack([0.1 * np.sin(s), 0.2 * np.cos(s), s], 1)).as_matrix()
    return Trajectory(t, p, R)


def transformed(gt: Trajectory, seed: int, scale: float = 1.0) -> tuple:
    rot = Rotation.random(random_state=seed).as_matrix()
    trans = np.random.default_rng(seed).normal(size=3) * 5
    return gt.t_ns, scale * gt.p_wb @ rot.T + trans, rot @ gt.R_wb
