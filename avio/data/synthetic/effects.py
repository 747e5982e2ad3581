"""Camera effects applied to the rendered radiance: exposure changes, blur, vignetting, noise.

These are the domain-shift knobs; each is off or mild by default and deterministic given the
per-frame random generator.
"""

from __future__ import annotations

import cv2
import numpy as np


def light_gain(t_s: float, level: float, change: float, period_s: float) -> float:
    """Global illumination factor at time ``t_s``: ``level * (1 + change * sin(2 pi t / T))``."""
    if change == 0.0:
        return float(level)
    return float(level * (1.0 + change * np.sin(2.0 * np.pi * t_s / period_s)))


def vignetting_mask(width: int, height: int, strength: float) -> np.ndarray | None:
    """Radial fall-off ``1 - strength * (r / r_corner)^2`` (None when strength is 0)."""
    if strength <= 0.0:
        return None
    x = (np.arange(width) - 0.5 * (width - 1)) / (0.5 * width)
    y = (np.arange(height) - 0.5 * (height - 1)) / (0.5 * height)
    r2 = (x[None] ** 2 + y[:, None] ** 2) / 2.0
    return (1.0 - strength * r2).astype(np.float32)


def motion_blur_kernel(flow_px: np.ndarray) -> np.ndarray | None:
    """Normalised line kernel along the image motion during the exposure (None if < 0.5 px)."""
    length = float(np.hypot(*flow_px))
    if length < 0.5:
        return None
    n = int(np.ceil(length)) | 1
    n = max(n, 3)
    k = np.zeros((n, n), np.float32)
    steps = 4 * n
    s = np.linspace(-0.5, 0.5, steps)
    xs = (n - 1) / 2 + s * flow_px[0]
    ys = (n - 1) / 2 + s * flow_px[1]
    np.add.at(k, (np.clip(np.round(ys), 0, n - 1).astype(int),
                  np.clip(np.round(xs), 0, n - 1).astype(int)), 1.0)
    return k / k.sum()


def apply_effects(
    radiance: np.ndarray,
    rng: np.random.Generator,
    gain: float,
    vignette: np.ndarray | None,
    blur_sigma: float,
    blur_kernel: np.ndarray | None,
    noise_sigma: float,
) -> np.ndarray:
    """Radiance (float32 grey levels) -> 8-bit image; noise grows with brightness (shot-like).

    ``noise_sigma`` is the standard deviation at mid grey (128), ``sqrt(0.3 + 0.7 I / 128)``
    times it elsewhere.
    """
    img = radiance * np.float32(gain)  # a new array: the effects below work in place
    if vignette is not None:
        img *= vignette
    if blur_kernel is not None:
        img = cv2.filter2D(img, -1, blur_kernel, borderType=cv2.BORDER_REFLECT)
    if blur_sigma > 0.0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma, borderType=cv2.BORDER_REFLECT)
    if noise_sigma > 0.0:
        # Triangular noise (sum of two uniforms, unit variance): close to Gaussian, 3x cheaper.
        n = rng.random(img.shape, dtype=np.float32)
        n += rng.random(img.shape, dtype=np.float32)
        n -= np.float32(1.0)
        sigma = np.sqrt(np.maximum(img, 0.0) * np.float32(0.7 / 128.0) + np.float32(0.3))
        sigma *= np.float32(noise_sigma * np.sqrt(6.0))
        sigma *= n
        img += sigma
    np.clip(img, 0.0, 255.0, out=img)
    img += np.float32(0.5)  # round half up
    return img.astype(np.uint8)
