"""The generator's knobs: image size, scene, textures, the domain-shift controls and an optional
sudden fast turn (the fault matrix's rotation burst)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from avio.data.synthetic.imu_synth import SAMPLINGS
from avio.errors import ConfigError


def _knob(default, help_text: str):
    """A knob field with its command-line help."""
    return field(default=default, metadata={"help": help_text})


@dataclass(frozen=True)
class Knobs:
    """Everything besides preset, length and seed that changes the sequence's bytes."""

    width: int = _knob(752, "image width (intrinsics scaled from EuRoC 752 x 480)")
    height: int = _knob(480, "image height")
    scene: str | None = _knob(None, "room | hall | corridor | random; None: the preset's scene")
    texture_set: str = _knob("all", "a named set (textures.TEXTURE_SETS) or 'name,name,...'")
    texture_size: int = _knob(512, "texels per tile at mip level 0")
    contrast: float = _knob(1.0, "scales every surface's texture contrast")
    light_level: float = _knob(1.0, "global illumination (exposure) factor")
    light_change: float = _knob(0.0, "relative amplitude of a slow sinusoidal lighting change")
    light_period_s: float = _knob(8.0, "period of the lighting change (s)")
    aggressiveness: float = _knob(1.0, "motion time scale: speeds x k, accelerations x k^2")
    image_noise: float = _knob(1.5, "grey-level noise sigma at mid grey (shot-noise-like growth)")
    blur_sigma: float = _knob(0.0, "Gaussian blur (pixels)")
    exposure_ms: float = _knob(0.0, "motion blur exposure (0 = none)")
    vignetting: float = _knob(0.25, "relative fall-off in the image corners")
    imu_noise: float = _knob(1.0, "scale of the white noise and bias random walk")
    imu_bias: float = _knob(1.0, "scale of the random initial biases")
    imu_sampling: str = _knob("instant", "'instant' (analytic) or 'interval' (GTSAM-exact, tests)")
    rotation_burst_deg: float = _knob(0.0, "extra yaw of a sudden fast turn (deg, 0 = none)")
    rotation_burst_s: float = _knob(0.5, "its duration (s; a quintic smoothstep, peak rate "
                                    "1.875 x deg / duration)")
    rotation_burst_at_s: float = _knob(5.0, "its start (s after the first IMU sample)")

    def to_dict(self) -> dict:
        """The knobs as a dict, leaving out the rotation-burst knobs when there is no burst.

        What ``synthetic.yaml`` records and cache keys hash: sequences without a burst keep the
        bytes and keys they had before the burst knobs existed (missing knobs take defaults).
        """
        values = dataclasses.asdict(self)
        if self.rotation_burst_deg == 0:
            for name in BURST_KNOBS:
                values.pop(name)
        return values

    @classmethod
    def from_dict(cls, values: dict) -> Knobs:
        """Knobs from keyword values, rejecting unknown names and out-of-range values."""
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown knobs {sorted(unknown)}")
        knobs = cls(**values)
        knobs.validate()
        return knobs

    def validate(self) -> None:
        """Raise ConfigError for out-of-range values."""
        if self.width < 16 or self.height < 16:
            raise ConfigError(f"image size {self.width}x{self.height} too small")
        for name in ("contrast", "light_level", "light_period_s", "aggressiveness"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be positive")
        for name in ("image_noise", "blur_sigma", "exposure_ms", "imu_noise", "imu_bias",
                     "light_change"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if self.imu_sampling not in SAMPLINGS:
            raise ConfigError(f"imu_sampling must be one of {SAMPLINGS}")
        if not 0.0 <= self.vignetting < 1.0:
            raise ConfigError("vignetting must be in [0, 1)")
        if not math.isfinite(self.rotation_burst_deg):
            raise ConfigError("rotation_burst_deg must be finite")
        if not (self.rotation_burst_s > 0 and math.isfinite(self.rotation_burst_s)):
            raise ConfigError(f"rotation_burst_s must be positive, got {self.rotation_burst_s}")
        if not (self.rotation_burst_at_s >= 0 and math.isfinite(self.rotation_burst_at_s)):
            raise ConfigError(f"rotation_burst_at_s must be >= 0, got {self.rotation_burst_at_s}")


#: The rotation-burst knobs (recorded only when there is a burst, see :meth:`Knobs.to_dict`).
BURST_KNOBS = ("rotation_burst_deg", "rotation_burst_s", "rotation_burst_at_s")
