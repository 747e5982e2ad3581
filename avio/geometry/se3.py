"""SE(3) in torch with GTSAM's Pose3 conventions, plus numpy <-> ``gtsam.Pose3`` helpers.

Poses are carried as a rotation (..., 3, 3) and a translation (..., 3). Tangent vectors are
xi = [omega (rotation), v (translation)], and perturbations act on the right: T * Exp(xi).
The gtsam 4.3 wheel is built with ``GTSAM_POSE3_EXPMAP``: ``Pose3.retract == T * Expmap`` and
``localCoordinates == Logmap(T1^-1 T2)`` (checked in ``tests/test_geometry_se3.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from avio.geometry import so3

_SMALL = 1e-3  # below this angle (rad) the Q-matrix uses its Taylor series


def compose(R1: torch.Tensor, t1: torch.Tensor, R2: torch.Tensor, t2: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """T1 * T2 for batched (R, t) pairs."""
    return R1 @ R2, (R1 @ t2[..., None])[..., 0] + t1


def inverse(R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """T^-1 for batched (R, t)."""
    Rt = R.transpose(-1, -2)
    return Rt, -(Rt @ t[..., None])[..., 0]


def between(R1: torch.Tensor, t1: torch.Tensor, R2: torch.Tensor, t2: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """T1^-1 * T2 (GTSAM ``Pose3.between``)."""
    Ri, ti = inverse(R1, t1)
    return compose(Ri, ti, R2, t2)


def expmap(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """GTSAM ``Pose3.Expmap``: (..., 6) [omega, v] -> (R, t) with t = Jl(omega) v."""
    w, v = xi[..., :3], xi[..., 3:]
    R = so3.exp(w)
    Jl = so3.right_jacobian(w).transpose(-1, -2)  # Jl(w) = Jr(w)^T
    return R, (Jl @ v[..., None])[..., 0]


def logmap(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """GTSAM ``Pose3.Logmap``: (R, t) -> (..., 6) [omega, Jl(omega)^-1 t]."""
    w = so3.log(R)
    Jl_inv = so3.right_jacobian_inv(w).transpose(-1, -2)
    return torch.cat([w, (Jl_inv @ t[..., None])[..., 0]], -1)


def retract(R: torch.Tensor, t: torch.Tensor, xi: torch.Tensor
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """GTSAM ``Pose3.retract``: T * Exp(xi)."""
    dR, dt = expmap(xi)
    return compose(R, t, dR, dt)


def local_coordinates(R1: torch.Tensor, t1: torch.Tensor, R2: torch.Tensor, t2: torch.Tensor
                      ) -> torch.Tensor:
    """GTSAM ``Pose3.localCoordinates``: Logmap(T1^-1 T2), so retract(T1, result) == T2."""
    return logmap(*between(R1, t1, R2, t2))


def _q_matrix(w: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Barfoot's Q(omega, v) block of the SE(3) left Jacobian (TRO 2014, eq. 102)."""
    W, V = so3.hat(w), so3.hat(v)
    th2 = (w * w).sum(-1)
    small = th2 < _SMALL * _SMALL
    safe2 = torch.where(small, torch.ones_like(th2), th2)
    th = torch.sqrt(safe2)
    s, c = torch.sin(th), torch.cos(th)
    c1 = torch.where(small, 1 / 6 - th2 / 120, (th - s) / safe2 / th)
    c2 = torch.where(small, 1 / 24 - th2 / 720, (safe2 + 2 * c - 2) / (2 * safe2 * safe2))
    c3 = torch.where(small, 1 / 120 - th2 / 2520,
                     (2 * th - 3 * s + th * c) / (2 * safe2 * safe2 * th))
    WV, VW = W @ V, V @ W
    WVW = WV @ W
    c1, c2, c3 = (x[..., None, None] for x in (c1, c2, c3))
    return (0.5 * V + c1 * (WV + VW + WVW) + c2 * (W @ WV + VW @ W - 3 * WVW)
            + c3 * (WVW @ W + W @ WVW))


def expmap_derivative(xi: torch.Tensor) -> torch.Tensor:
    """GTSAM ``Pose3.ExpmapDerivative``: right Jacobian (..., 6, 6), Exp(xi+d) ~ Exp(xi)Exp(J d)."""
    w, v = xi[..., :3], xi[..., 3:]
    Jr = so3.right_jacobian(w)
    Q = _q_matrix(-w, -v)
    top = torch.cat([Jr, torch.zeros_like(Jr)], -1)
    bottom = torch.cat([Q, Jr], -1)
    return torch.cat([top, bottom], -2)


def to_matrix(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(R, t) -> homogeneous (..., 4, 4)."""
    top = torch.cat([R, t[..., None]], -1)
    last = torch.zeros(*R.shape[:-2], 1, 4, dtype=R.dtype, device=R.device)
    last[..., 0, 3] = 1
    return torch.cat([top, last], -2)


def pose_to_gtsam(R: np.ndarray, t: np.ndarray):  # -> gtsam.Pose3
    """numpy rotation (3,3) and translation (3,) -> ``gtsam.Pose3`` (float64)."""
    import gtsam  # here for start-up time (~0.3 s): the torch SE(3) math needs no gtsam

    return gtsam.Pose3(gtsam.Rot3(np.asarray(R, dtype=np.float64)),
                       np.asarray(t, dtype=np.float64).reshape(3))


def pose_from_gtsam(pose) -> tuple[np.ndarray, np.ndarray]:
    """``gtsam.Pose3`` -> numpy rotation (3,3) and translation (3,)."""
    return np.array(pose.rotation().matrix()), np.array(pose.translation()).reshape(3)


def matrix_to_gtsam(T: np.ndarray):  # -> gtsam.Pose3
    """Homogeneous (4,4) numpy matrix -> ``gtsam.Pose3``."""
    T = np.asarray(T, dtype=np.float64)
    return pose_to_gtsam(T[:3, :3], T[:3, 3])
