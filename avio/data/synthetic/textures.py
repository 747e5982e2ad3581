"""Tileable grey textures from scikit-image's bundled photos, packed with mip levels in one atlas.

The atlas lets the renderer look every pixel up with a single ``cv2.remap`` per mip level: each
texture is a column, its mip levels are stacked downwards, and every level carries a wrapped
border so that bilinear filtering across a tile seam reads the opposite edge (seamless tiling).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import skimage.data

from avio.errors import ConfigError

# Photos that scikit-image ships inside its wheel (no download needed).
TEXTURE_SETS: dict[str, tuple[str, ...]] = {
    "all": (
        "camera", "astronaut", "brick", "grass", "gravel", "coffee", "chelsea", "rocket",
        "text", "moon", "page", "coins", "clock", "hubble_deep_field", "immunohistochemistry",
    ),
    # Two disjoint sets for texture domain-shift experiments.
    "materials": ("brick", "grass", "gravel", "moon", "coins", "hubble_deep_field",
                  "immunohistochemistry"),
    "photos": ("camera", "astronaut", "coffee", "chelsea", "rocket", "text", "page", "clock"),
}

_PAD = 2  # wrapped border (pixels) around every mip level


def _load_gray(name: str) -> np.ndarray:
    """One scikit-image sample photo as float32 grey in [0, 255]."""
    loader = getattr(skimage.data, name, None)
    if loader is None:
        raise ConfigError(f"unknown texture {name!r} (not in skimage.data)")
    img = np.asarray(loader())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def make_seamless(img: np.ndarray, band: float = 0.2) -> np.ndarray:
    """Cross-fade a square image with its half-period roll near the borders (``band`` of the
    width each side), first along x then y, so that it tiles without a visible seam."""
    n = img.shape[0]
    edge = np.minimum(np.arange(n) + 0.5, n - 0.5 - np.arange(n)) / (band * n)
    w = np.clip(edge, 0.0, 1.0).astype(np.float32)
    w = w * w * (3 - 2 * w)  # smoothstep
    out = img * w[None, :] + np.roll(img, n // 2, axis=1) * (1.0 - w[None, :])
    out = out * w[:, None] + np.roll(out, n // 2, axis=0) * (1.0 - w[:, None])
    return out.astype(np.float32)


def prepare_texture(name: str, size: int) -> np.ndarray:
    """Square, tileable, zero-mean unit-std float32 texture of ``size`` x ``size``."""
    img = _load_gray(name)
    h, w = img.shape
    s = min(h, w)
    img = img[(h - s) // 2 : (h - s) // 2 + s, (w - s) // 2 : (w - s) // 2 + s]
    interp = cv2.INTER_AREA if s > size else cv2.INTER_CUBIC
    img = cv2.resize(img, (size, size), interpolation=interp)
    img = make_seamless(img)
    std = float(img.std())
    if std < 1e-3:
        raise ConfigError(f"texture {name!r} is flat")
    return ((img - img.mean()) / std).astype(np.float32)


@dataclass(frozen=True)
class TextureAtlas:
    """All textures and their mip levels in one 2-channel float32 image, plus lookup tables.

    Channel 0 of level ``l`` holds level ``l`` itself, channel 1 the next coarser level
    upsampled to level ``l``'s grid, so one bilinear remap fetches both levels of a trilinear
    lookup at the same coordinates.
    """

    image: np.ndarray  # (Ha, Wa, 2) float32, zero-mean unit-std texels
    names: tuple[str, ...]
    size: int  # texels along a level-0 tile
    levels: int
    x_base: np.ndarray  # (n_textures,) float32: atlas column of texel 0 of each texture
    y_base: np.ndarray  # (levels,) float32: atlas row of texel 0 of each mip level
    level_size: np.ndarray  # (levels,) float32: texels along a tile at each level


def _upsample2_wrap(level: np.ndarray) -> np.ndarray:
    """Bilinear 2x upsampling of a tileable image, wrapping at the borders."""
    n = level.shape[0]
    padded = np.pad(level, 2, mode="wrap")
    up = cv2.resize(padded, (2 * n + 8, 2 * n + 8), interpolation=cv2.INTER_LINEAR)
    return up[4 : 4 + 2 * n, 4 : 4 + 2 * n]


@lru_cache(maxsize=2)
def build_atlas(names: tuple[str, ...], size: int = 512, min_level_size: int = 4) -> TextureAtlas:
    """Pack the textures ``names`` (each ``size`` x ``size``, a power of two) with mips.

    Cached (the last two atlases): the arrays are shared and read-only.
    """
    if size & (size - 1) or size < 8:
        raise ConfigError(f"texture size must be a power of two >= 8, got {size}")
    if not names:
        raise ConfigError("empty texture set")
    sizes = []
    s = size
    while s >= min_level_size:
        sizes.append(s)
        s //= 2
    col_w = size + 2 * _PAD
    heights = [sz + 2 * _PAD for sz in sizes]
    atlas = np.zeros((sum(heights), col_w * len(names), 2), np.float32)
    y0 = np.cumsum([0] + heights[:-1])
    for t, name in enumerate(names):
        pyramid = [prepare_texture(name, size)]
        for sz in sizes[1:]:
            pyramid.append(cv2.resize(pyramid[-1], (sz, sz), interpolation=cv2.INTER_AREA))
        for li, sz in enumerate(sizes):
            coarse = _upsample2_wrap(pyramid[li + 1]) if li + 1 < len(sizes) else pyramid[li]
            pair = np.stack([pyramid[li], coarse], axis=-1)
            padded = np.pad(pair, ((_PAD, _PAD), (_PAD, _PAD), (0, 0)), mode="wrap")
            atlas[y0[li] : y0[li] + sz + 2 * _PAD, t * col_w : t * col_w + sz + 2 * _PAD] = padded
    atlas.flags.writeable = False
    return TextureAtlas(
        image=atlas,
        names=tuple(names),
        size=size,
        levels=len(sizes),
        x_base=(np.arange(len(names)) * col_w + _PAD).astype(np.float32),
        y_base=(y0 + _PAD).astype(np.float32),
        level_size=np.array(sizes, np.float32),
    )


def texture_names(texture_set: str) -> tuple[str, ...]:
    """The photo names of a named set, or a comma-separated list of skimage names."""
    if texture_set in TEXTURE_SETS:
        return TEXTURE_SETS[texture_set]
    names = tuple(n.strip() for n in texture_set.split(",") if n.strip())
    if not names:
        raise ConfigError(f"unknown texture set {texture_set!r}; sets: {sorted(TEXTURE_SETS)}")
    return names
