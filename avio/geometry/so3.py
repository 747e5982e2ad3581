"""SO(3) in torch, batched and differentiable, with GTSAM's conventions (Rot3 Expmap/Logmap).

Right Jacobians follow GTSAM's ``Rot3::ExpmapDerivative`` / ``LogmapDerivative``:
``Exp(w + dw) ≈ Exp(w) Exp(Jr(w) dw)``. Small angles use Taylor series so that gradients stay
finite at zero (``torch.autograd.gradcheck`` passes in float64).
"""

from __future__ import annotations

import torch

_SMALL = 1e-4  # below this angle (rad) the Taylor branches are used


def hat(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) skew-symmetric matrix with hat(a) b = a x b."""
    z = torch.zeros_like(w[..., 0])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return torch.stack(
        [torch.stack([z, -zz, y], -1), torch.stack([zz, z, -x], -1), torch.stack([-y, x, z], -1)],
        -2,
    )


def vee(W: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) skew matrix -> (..., 3)."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def _theta(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Angle, squared angle and a mask of small angles, with a safe angle for the large branch."""
    theta2 = (w * w).sum(-1)
    small = theta2 < _SMALL * _SMALL
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    return torch.sqrt(safe2), theta2, small


def exp(w: torch.Tensor) -> torch.Tensor:
    """Exponential map (..., 3) -> (..., 3, 3) (Rodrigues)."""
    th, th2, small = _theta(w)
    a = torch.where(small, 1 - th2 / 6 + th2 * th2 / 120, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, (1 - torch.cos(th)) / (th * th))
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return eye + a[..., None, None] * W + b[..., None, None] * (W @ W)


def log(R: torch.Tensor) -> torch.Tensor:
    """Logarithm map (..., 3, 3) -> (..., 3), angle in [0, pi]; robust near 0 and near pi."""
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos = ((tr - 1) / 2).clamp(-1.0, 1.0)
    v = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin = 0.5 * v.norm(dim=-1)
    th = torch.atan2(sin, cos)
    small = th < 1e-4
    near_pi = cos < -0.999
    safe_sin = torch.where(small | near_pi, torch.ones_like(sin), sin)
    safe_th = torch.where(small, torch.ones_like(th), th)
    # Generic branch: theta / (2 sin theta) * v; small: (1/2 + theta^2/12) * v.
    gen = (safe_th / (2 * safe_sin))[..., None] * v
    sm = (0.5 + th * th / 12)[..., None] * v
    out = torch.where(small[..., None], sm, gen)
    if bool(near_pi.any()):
        out = torch.where(near_pi[..., None], _log_near_pi(R, th), out)
    return out


def _log_near_pi(R: torch.Tensor, th: torch.Tensor) -> torch.Tensor:
    """Log for angles close to pi, from the symmetric part (axis from the largest diagonal)."""
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    B = (R + R.transpose(-1, -2)) / 2 - torch.cos(th)[..., None, None] * eye
    diag = torch.diagonal(B, dim1=-2, dim2=-1).clamp_min(0)
    k = diag.argmax(-1)
    col = torch.gather(B, -1, k[..., None, None].expand(*B.shape[:-1], 1))[..., 0]
    axis = col / col.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sign = torch.where((axis * v).sum(-1) < 0, -1.0, 1.0).to(R.dtype)
    return axis * (sign * th)[..., None]


def right_jacobian(w: torch.Tensor) -> torch.Tensor:
    """Right Jacobian Jr(w) (GTSAM ``Rot3::ExpmapDerivative``)."""
    th, th2, small = _theta(w)
    a = torch.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, (1 - torch.cos(th)) / (th * th))
    b = torch.where(small, 1.0 / 6 - th2 / 120 + th2 * th2 / 5040, (th - torch.sin(th)) / (th**3))
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return eye - a[..., None, None] * W + b[..., None, None] * (W @ W)


def right_jacobian_inv(w: torch.Tensor) -> torch.Tensor:
    """Inverse right Jacobian Jr(w)^-1 (GTSAM ``Rot3::LogmapDerivative``)."""
    th, th2, small = _theta(w)
    c = torch.where(
        small,
        1.0 / 12 + th2 / 720 + th2 * th2 / 30240,
        1 / (th * th) - (1 + torch.cos(th)) / (2 * th * torch.sin(th)),
    )
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return eye + 0.5 * W + c[..., None, None] * (W @ W)
