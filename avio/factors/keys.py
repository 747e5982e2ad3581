"""GTSAM keys of the window's variables: X pose, V velocity, B bias per keyframe, D per patch."""

from __future__ import annotations

import gtsam


def X(k: int) -> int:
    """Key of keyframe k's body pose T_wb (Pose3)."""
    return gtsam.symbol("x", k)


def V(k: int) -> int:
    """Key of keyframe k's world velocity (Vector3)."""
    return gtsam.symbol("v", k)


def B(k: int) -> int:
    """Key of keyframe k's IMU bias (imuBias.ConstantBias, [acc, gyro])."""
    return gtsam.symbol("b", k)


def D(p: int) -> int:
    """Key of patch p's inverse depth (Vector1)."""
    return gtsam.symbol("d", p)
