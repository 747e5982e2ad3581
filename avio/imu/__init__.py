"""Differentiable IMU preintegration matching GTSAM, its residuals and the IMU loss."""

from avio.imu.params import combined_preintegration_params, preintegration_params
from avio.imu.preintegration import (
    Preintegration,
    intervals_from_samples,
    merge_samples,
    preintegrate,
    preintegrate_samples,
)
from avio.imu.residuals import (
    combined_residual_covariance,
    imu_loss,
    imu_loss_terms,
    imu_residual,
    residual_covariance,
)

__all__ = [
    "Preintegration", "intervals_from_samples", "merge_samples", "preintegrate",
    "preintegrate_samples", "imu_loss", "imu_loss_terms", "imu_residual", "residual_covariance",
    "combined_residual_covariance", "preintegration_params", "combined_preintegration_params",
]
