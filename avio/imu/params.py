"""GTSAM preintegration parameters of an ``ImuNoise`` (the torch preintegration reads it as is).

Densities are continuous-time, as in ``gtsam.PreintegrationParams`` and the ASL ``sensor.yaml``:
the discrete covariance of one sample held over ``dt`` is ``density**2 / dt``. The integration
noise (a position random walk GTSAM adds to absorb the zero-order hold) is
``ImuNoise.integration_sigma`` in m/s/sqrt(Hz); the default 1e-4 gives GTSAM's customary
``integrationCovariance = 1e-8 I``. Gravity is ``ImuNoise.gravity_vector``, (0, 0, -g).
"""

from __future__ import annotations

import numpy as np

from avio.data.types import ImuNoise


def _fill(p, noise: ImuNoise) -> None:  # noqa: ANN001 - gtsam params object
    # gtsam imported here for start-up time (~0.3 s): the torch preintegration needs no gtsam.
    import gtsam

    p.setAccelerometerCovariance(np.eye(3) * noise.acc_noise_density**2)
    p.setGyroscopeCovariance(np.eye(3) * noise.gyro_noise_density**2)
    p.setIntegrationCovariance(np.eye(3) * noise.integration_sigma**2)
    # The torch residual (avio.imu.residuals) replicates the component-wise NavState chart:
    # pin it, since gtsam 4.3 defaults to the SE_2(3) Logmap chart.
    p.setImuFactorErrorMode(gtsam.ImuFactorErrorMode.ComponentWise)


def preintegration_params(noise: ImuNoise):  # noqa: ANN201 - gtsam.PreintegrationParams
    """``gtsam.PreintegrationParams`` with these densities and the component-wise error."""
    import gtsam  # start-up time, see _fill

    p = gtsam.PreintegrationParams(noise.gravity_vector)
    _fill(p, noise)
    return p


def combined_preintegration_params(noise: ImuNoise):  # noqa: ANN201 - gtsam combined params
    """``gtsam.PreintegrationCombinedParams`` (adds the bias random walks) for I_RW."""
    import gtsam  # start-up time, see _fill

    p = gtsam.PreintegrationCombinedParams(noise.gravity_vector)
    _fill(p, noise)
    p.setBiasAccCovariance(np.eye(3) * noise.acc_random_walk**2)
    p.setBiasOmegaCovariance(np.eye(3) * noise.gyro_random_walk**2)
    return p
