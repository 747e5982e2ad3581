"""The generator's knobs: image size, scene, textures and the domain-shift controls."""

from __future__ import annotations

import dataclasses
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
