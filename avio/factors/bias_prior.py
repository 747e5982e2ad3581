"""Learned-bias-prior factor (paper Eq. 11-12): b_k - b_hat_k with hand-set sigmas.

The residual and Jacobian come from the C++ kernel ``avio._cpp.bias_prior``, wrapped in a
``gtsam.CustomFactor`` on one ``imuBias.ConstantBias`` key (vector order [acc(3), gyro(3)]);
GTSAM whitens with a diagonal noise model of the same sigmas. ``bias_prior_whitened`` is the
torch twin for the torch Gauss-Newton.
"""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np
import torch

from avio import _cpp
from avio.errors import ConfigError


def _sigmas(sigma_acc: float | Sequence[float], sigma_gyro: float | Sequence[float]) -> np.ndarray:
    s = np.concatenate([np.broadcast_to(np.asarray(sigma_acc, dtype=np.float64), (3,)),
                        np.broadcast_to(np.asarray(sigma_gyro, dtype=np.float64), (3,))])
    if not (np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ConfigError(f"bias prior sigmas must be finite and > 0, got {s.tolist()}")
    return s


def bias_prior_factor(
    key_b: int,
    b_hat_acc: Sequence[float],
    b_hat_gyro: Sequence[float],
    sigma_acc: float | Sequence[float],
    sigma_gyro: float | Sequence[float],
) -> gtsam.CustomFactor:
    """Prior b ~ N(b_hat, diag(sigma^2)) on the ConstantBias at ``key_b`` (scalar or 3 sigmas)."""
    sigmas = _sigmas(sigma_acc, sigma_gyro)
    b_hat = np.concatenate([np.asarray(b_hat_acc, dtype=np.float64).reshape(3),
                            np.asarray(b_hat_gyro, dtype=np.float64).reshape(3)])[None]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:  # noqa: ANN001
        b = values.atConstantBias(this.keys()[0]).vector()[None]
        r, J = _cpp.bias_prior(b, b_hat, sigmas, whiten=False)
        if H is not None:
            H[0] = J[0]
        return r[0]

    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sigmas), [key_b], error)


def bias_prior_whitened(
    b_acc: torch.Tensor, b_gyro: torch.Tensor, b_hat_acc: torch.Tensor, b_hat_gyro: torch.Tensor,
    sigma_acc: float | Sequence[float], sigma_gyro: float | Sequence[float],
) -> torch.Tensor:
    """(..., 6) whitened residual [(b_a - b_hat_a)/s_a, (b_g - b_hat_g)/s_g] in torch."""
    s = torch.as_tensor(_sigmas(sigma_acc, sigma_gyro), dtype=b_acc.dtype, device=b_acc.device)
    return torch.cat([b_acc - b_hat_acc, b_gyro - b_hat_gyro], -1) / s
