"""IMU noise parameters shared by the torch preintegration and GTSAM's PreintegrationParams.

Densities are continuous-time, as in ``gtsam.PreintegrationParams`` and the ASL ``sensor.yaml``:
the discrete covariance of one sample held over ``dt`` is ``density**2 / dt``. The integration
noise (a position random walk GTSAM adds to absorb the zero-order hold) is ``integration_sigma``
in m/s/sqrt(Hz); the default 1e-4 gives GTSAM's customary ``integrationCovariance = 1e-8 I``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.data.types import ImuNoise


@dataclass(frozen=True)
class ImuParams:
    """Continuous-time IMU noise densities and gravity (world frame, z up)."""

    acc_noise_density: float  # m/s^2/sqrt(Hz)
    gyro_noise_density: float  # rad/s/sqrt(Hz)
    acc_random_walk: float  # m/s^3/sqrt(Hz)
    gyro_random_walk: float  # rad/s^2/sqrt(Hz)
    integration_sigma: float = 1e-4  # m/s/sqrt(Hz) -> integrationCovariance = 1e-8 I
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)

    def __post_init__(self) -> None:
        for name in ("acc_noise_density", "gyro_noise_density", "acc_random_walk",
                     "gyro_random_walk"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ImuParams.{name} must be positive and finite, got {value}")
        if not (np.isfinite(self.integration_sigma) and self.integration_sigma >= 0):
            raise ValueError(
                f"ImuParams.integration_sigma must be >= 0, got {self.integration_sigma}"
            )
        if len(self.gravity) != 3:
            raise ValueError(f"ImuParams.gravity must have 3 components, got {self.gravity}")

    @staticmethod
    def from_noise(noise: ImuNoise, integration_sigma: float = 1e-4) -> ImuParams:
        """Parameters from the dataset's ``imu0/sensor.yaml`` record (gravity 9.81 along -z)."""
        return ImuParams(
            acc_noise_density=float(noise.acc_noise_density),
            gyro_noise_density=float(noise.gyro_noise_density),
            acc_random_walk=float(noise.acc_random_walk),
            gyro_random_walk=float(noise.gyro_random_walk),
            integration_sigma=float(integration_sigma),
        )

    @property
    def gravity_np(self) -> np.ndarray:
        """Gravity as a float64 (3,) array."""
        return np.asarray(self.gravity, dtype=np.float64)

    def _fill(self, p) -> None:  # noqa: ANN001 - gtsam params object
        import gtsam  # here for start-up time (~0.3 s): the torch preintegration needs no gtsam

        p.setAccelerometerCovariance(np.eye(3) * self.acc_noise_density**2)
        p.setGyroscopeCovariance(np.eye(3) * self.gyro_noise_density**2)
        p.setIntegrationCovariance(np.eye(3) * self.integration_sigma**2)
        # The torch residual (avio.imu.residuals) replicates the component-wise NavState chart:
        # pin it, since gtsam 4.3 defaults to the SE_2(3) Logmap chart.
        p.setImuFactorErrorMode(gtsam.ImuFactorErrorMode.ComponentWise)

    def to_gtsam(self):  # noqa: ANN201 - gtsam.PreintegrationParams
        """``gtsam.PreintegrationParams`` with these densities and the component-wise error."""
        import gtsam  # see _fill

        p = gtsam.PreintegrationParams(self.gravity_np)
        self._fill(p)
        return p

    def to_gtsam_combined(self):  # noqa: ANN201 - gtsam.PreintegrationCombinedParams
        """``gtsam.PreintegrationCombinedParams`` (adds the bias random walks) for I_RW."""
        import gtsam  # see _fill

        p = gtsam.PreintegrationCombinedParams(self.gravity_np)
        self._fill(p)
        p.setBiasAccCovariance(np.eye(3) * self.acc_random_walk**2)
        p.setBiasOmegaCovariance(np.eye(3) * self.gyro_random_walk**2)
        return p
