"""Damped Schur-complement solve of a GN system with one scalar (inverse depth) per patch.

Damping is a fixed additive lambda on every free variable, i.e. (H + lambda I) dx = g, the
same as the GTSAM side adds as isotropic zero-mean Jacobian factors (see ``gtsam_window``).
The reduced state system is solved by Cholesky; should Cholesky fail (float32 round-off on a
near-singular system), the solve is retried once, with a RuntimeWarning, with a jitter of 1e-6
times the largest diagonal entry, so that the step and its gradient stay finite (DPVO's damping
idea); if that fails too, FloatingPointError.
"""

from __future__ import annotations

import warnings

import torch

from avio.backend.visual_terms import NormalEquations
from avio.errors import ArgumentError


def schur_solve(ne: NormalEquations, free: torch.Tensor, damping: float
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve (H + damping I) [dx; dd] = [g_x; g_d] with dx fixed to 0 where ``free`` is False.

    Returns dx (n,) and dd (P,). Depths seen by no valid edge (H_dd == 0, no damping) get dd = 0.
    """
    if damping < 0:
        raise ArgumentError(f"damping must be >= 0, got {damping}")
    idx = free.nonzero()[:, 0]
    n_free = idx.numel()
    Hdd = ne.H_dd + damping
    Hdd_safe = torch.where(Hdd > 0, Hdd, torch.ones_like(Hdd))
    gd = ne.g_d
    dx = torch.zeros_like(ne.g_x)
    if n_free == 0:
        return dx, torch.where(Hdd > 0, gd / Hdd_safe, torch.zeros_like(gd))
    rows = ne.xd_rows
    if rows is not None and n_free == ne.g_x.shape[0]:
        # Every state free and H_xd stored on its nonzero rows only: reduce those rows.
        Hxx, gx, Hxd = ne.H_xx, ne.g_x, ne.H_xd
        eye = torch.eye(n_free, dtype=Hxx.dtype, device=Hxx.device)
        Q = Hxd / Hdd_safe
        S = (Hxx + damping * eye).index_put((rows[:, None], rows[None, :]), -(Q @ Hxd.T),
                                            accumulate=True)
        y = gx.index_put((rows,), -(Q @ gd), accumulate=True)
    else:
        rows = None
        Hxx = ne.H_xx[idx][:, idx]
        Hxd = ne.dense_H_xd()[idx]
        gx = ne.g_x[idx]
        eye = torch.eye(n_free, dtype=Hxx.dtype, device=Hxx.device)
        Q = Hxd / Hdd_safe
        S = Hxx + damping * eye - Q @ Hxd.T
        y = gx - Q @ gd
    S = 0.5 * (S + S.T)
    L, info = torch.linalg.cholesky_ex(S)
    if int(info) != 0:
        warnings.warn("reduced GN system not positive definite in "
                      f"{S.dtype}; retrying with a 1e-6 relative jitter", RuntimeWarning,
                      stacklevel=2)
        jitter = 1e-6 * S.diagonal().abs().max().clamp_min(1.0)
        L, info = torch.linalg.cholesky_ex(S + jitter * eye)
        if int(info) != 0:
            raise FloatingPointError("reduced GN system is not positive definite")
    dx_free = torch.cholesky_solve(y[:, None], L)[:, 0]
    dx = dx.index_put((idx,), dx_free)
    dx_rows = dx_free if rows is None else dx_free[rows]
    dd = torch.where(Hdd > 0, (gd - Hxd.T @ dx_rows) / Hdd_safe, torch.zeros_like(gd))
    return dx, dd
