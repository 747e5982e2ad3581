"""Draw a random trajectory of a motion preset that stays inside a scene's free box."""

from __future__ import annotations

import numpy as np

from avio.data.synthetic.presets import MotionPreset
from avio.data.synthetic.trajectory import Sinusoids, Trajectory, time_warp


def _band(rng: np.random.Generator, band: tuple[float, float], shape) -> np.ndarray:
    """Log-uniform frequencies in ``band``."""
    return np.exp(rng.uniform(np.log(band[0]), np.log(band[1]), shape))


def random_trajectory(
    rng: np.random.Generator,
    motion: MotionPreset,
    free_lo: np.ndarray,
    free_hi: np.ndarray,
    duration_s: float,
    aggressiveness: float = 1.0,
    view_yaw: float | None = None,
    margin: float = 0.1,
) -> Trajectory:
    """A smooth trajectory whose body positions never leave ``[free_lo, free_hi]``.

    Amplitudes of the position sinusoids sum to at most the free half-extent (minus ``margin``,
    which covers the camera's offset from the body), so the bound holds for all time; the
    frequencies are then scaled to the preset's mean speed (capped by its max speed) and
    multiplied by ``aggressiveness``, which also speeds up the rotations.
    """
    centre = 0.5 * (free_lo + free_hi)
    half = np.maximum(0.5 * (free_hi - free_lo) - margin, 0.0)
    k = 3
    weights = rng.dirichlet(np.ones(k), size=3).T  # (K, 3), columns sum to 1
    budget = half * np.array([0.95, 0.95, motion.z_fill])
    bob = min(motion.bob_amp, 0.5 * budget[2])
    sway = min(0.6 * bob, 0.05 * budget[0], 0.05 * budget[1])
    budget -= np.array([sway, sway, bob])
    amp = weights * budget[None]
    freq = _band(rng, motion.pos_freq_hz, (k, 3))
    phase = rng.uniform(0, 2 * np.pi, (k, 3))
    base = Sinusoids(amp, freq, phase)
    # Scale the time so that the speed over a fixed 60 s warped span (or the sequence's own
    # span, if longer) has the preset's mean, capped by its maximum: a few fixed-point steps,
    # as the span's share of each period changes with the scale. The fixed span makes a
    # shorter sequence a prefix of a longer one with the same seed.
    tau_end = float(time_warp(np.array([duration_s]), motion.hover_s, motion.ramp_s)[0][0])
    tau = np.linspace(0.0, max(tau_end, 60.0), 6000)
    scale = 1.0
    for _ in range(4):
        speed = np.linalg.norm(base.scaled_time(scale).evaluate(tau)[1], axis=1)
        ratio = min(motion.mean_speed / max(speed.mean(), 1e-9),
                    motion.max_speed / max(speed.max(), 1e-9))
        scale *= ratio
    main = base.scaled_time(scale * aggressiveness)
    if bob > 0:  # walking: vertical bob at the step rate, lateral sway at half of it
        extra_amp = np.array([[0.0, 0.0, bob], [sway, sway, 0.0]])
        extra_freq = np.array([[1.0, 1.0, motion.bob_freq_hz]] * 2)
        extra_freq[1, :2] = motion.bob_freq_hz / 2
        extra_phase = rng.uniform(0, 2 * np.pi, (2, 3))
        main = Sinusoids(
            np.concatenate([main.amp, extra_amp]),
            np.concatenate([main.freq_hz, extra_freq]),
            np.concatenate([main.phase, extra_phase]),
        )
    yaw_scale = 0.3 if view_yaw is not None else 1.0
    yaw_amp = rng.dirichlet(np.ones(2))[:, None] * motion.yaw_amp * yaw_scale
    yaw = Sinusoids(
        yaw_amp, _band(rng, motion.yaw_freq_hz, (2, 1)) * aggressiveness,
        rng.uniform(0, 2 * np.pi, (2, 1)),
    )
    tilt_amp = np.zeros((4, 3))
    tilt_amp[:2, :2] = rng.dirichlet(np.ones(2), size=2).T * motion.tilt_amp
    tilt_amp[2:, :] = motion.jitter_amp * rng.uniform(0.5, 1.0, (2, 3))
    tilt_freq = np.concatenate([
        _band(rng, motion.tilt_freq_hz, (2, 3)) * aggressiveness,
        _band(rng, motion.jitter_freq_hz, (2, 3)),
    ])
    tilt = Sinusoids(tilt_amp, tilt_freq, rng.uniform(0, 2 * np.pi, (4, 3)))
    yaw0 = float(view_yaw) if view_yaw is not None else float(rng.uniform(-np.pi, np.pi))
    return Trajectory(
        centre=centre, position=main, yaw0=yaw0, yaw=yaw,
        tilt0=np.array([0.0, motion.pitch0, 0.0]), tilt=tilt,
        hover_s=motion.hover_s, ramp_s=motion.ramp_s,
    )
