"""Plain data records shared by every reader and consumer (one data structure per concept)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from avio.errors import ConfigError


@dataclass(frozen=True)
class ImuSamples:
    """IMU measurements in the IMU (= body) frame: times in ns, gyro in rad/s, accel in m/s^2."""

    t_ns: np.ndarray  # (N,) int64
    gyro: np.ndarray  # (N, 3) float64
    acc: np.ndarray  # (N, 3) float64

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        """Times in seconds (float64)."""
        return self.t_ns.astype(np.float64) * 1e-9

    def slice(self, start: int, stop: int) -> ImuSamples:
        """Samples ``start:stop`` as a new record."""
        return ImuSamples(self.t_ns[start:stop], self.gyro[start:stop], self.acc[start:stop])


@dataclass(frozen=True, kw_only=True)
class ImuNoise:
    """Continuous-time IMU noise model (units of the ASL ``imu0/sensor.yaml``) and gravity.

    The one record of IMU noise: the readers return it, the synthetic generator draws from it,
    the torch and GTSAM preintegrations (``avio.imu.params``) and the back-end window read it.
    Keyword-only, so that no positional order can swap the gyroscope and accelerometer values.
    The defaults are EuRoC-like (its ADIS16448's sensor.yaml, rounded). Densities are
    continuous-time: the discrete covariance of one sample held over ``dt`` is
    ``density**2 / dt``. ``integration_sigma`` is the position random walk GTSAM adds to absorb
    the zero-order hold; the default 1e-4 gives GTSAM's customary ``integrationCovariance =
    1e-8 I``. Gravity is a magnitude: the world frame is z up, so the gravity vector is
    (0, 0, -gravity). Invalid values raise ``ConfigError`` (readers re-raise it naming the file).
    """

    acc_noise_density: float = 2.0e-3  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = 1.7e-4  # rad/s/sqrt(Hz)
    acc_random_walk: float = 3.0e-3  # m/s^3/sqrt(Hz)
    gyro_random_walk: float = 1.9e-5  # rad/s^2/sqrt(Hz)
    integration_sigma: float = 1e-4  # m/s/sqrt(Hz) -> integrationCovariance = 1e-8 I
    gravity: float = 9.81  # m/s^2, magnitude along -z of the world
    rate_hz: float = 200.0

    def __post_init__(self) -> None:
        positive = ("acc_noise_density", "gyro_noise_density", "acc_random_walk",
                    "gyro_random_walk", "gravity", "rate_hz")
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ConfigError(f"ImuNoise.{f.name} must be a number, got {value!r}") from None
            if not math.isfinite(number) or (number <= 0 if f.name in positive else number < 0):
                bound = "> 0" if f.name in positive else ">= 0"
                raise ConfigError(f"ImuNoise.{f.name} must be finite and {bound}, got {value}")
            object.__setattr__(self, f.name, number)

    @property
    def gravity_vector(self) -> np.ndarray:
        """Gravity in the world frame (z up), (0, 0, -gravity), as a float64 (3,) array."""
        return np.array([0.0, 0.0, -self.gravity], dtype=np.float64)


@dataclass(frozen=True)
class PinholeCamera:
    """Undistorted pinhole camera: the only model downstream code sees."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def intrinsics(self) -> np.ndarray:
        """(fx, fy, cx, cy) as a float64 vector."""
        return np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same camera resampled to ``width`` x ``height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            int(width), int(height),
        )


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth body (IMU) states in the world frame; velocity and biases may be absent."""

    t_ns: np.ndarray  # (N,) int64
    p_wb: np.ndarray  # (N, 3)
    R_wb: np.ndarray  # (N, 3, 3)
    v_w: np.ndarray | None = None  # (N, 3)
    bg: np.ndarray | None = None  # (N, 3) gyro bias
    ba: np.ndarray | None = None  # (N, 3) accel bias

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def has_biases(self) -> bool:
        return self.bg is not None and self.ba is not None


@dataclass
class Frame:
    """One camera frame with the IMU that leads up to it.

    ``imu`` holds the samples from the previous frame's time to this frame's time, with both
    boundary samples interpolated at exactly those times, so consecutive intervals tile time.
    For the first frame it holds just the interpolated sample at the frame time.
    """

    index: int
    t_ns: int
    image: np.ndarray  # (H, W) uint8, undistorted (and resized if asked)
    imu: ImuSamples
    depth: np.ndarray | None = None  # (H, W) float32 metres, synthetic sequences only
    extras: dict = field(default_factory=dict)
