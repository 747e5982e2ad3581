"""Static lighting baked into light maps (smooth, world-fixed: brightness constancy holds).

Light maps live in the renderer's texture-coordinate space: a face's texture coordinates
``(s, t) = (u, v) / tile + offset`` occupy a strip of ``s`` disjoint from every other face's,
and the light-map texel at ``(s * k, t * k)`` shades that point, for one global density ``k``
(texels per texture tile). So the renderer finds a pixel's light-map texel from its texture
coordinates alone, without per-face lookups. Each texel holds two channels,
``brightness * shade`` and ``contrast * shade``: a pixel's grey level is ``A + B * texel``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avio.data.synthetic.scene import IN_PLANE, Face, Scene

_MARGIN_TEXELS = 3  # empty columns between the strips of two faces


def corner_occlusion(scene: Scene, face: Face, points: np.ndarray) -> np.ndarray:
    """Ambient-occlusion-like darkening (1 = none) near the room's edges and the floor."""
    d = np.full(len(points), np.inf)
    for a in range(3):
        if a != face.axis:
            d = np.minimum(d, np.minimum(points[:, a] - scene.room_lo[a],
                                         scene.room_hi[a] - points[:, a]))
    if face.axis != 2:  # vertical faces darken towards the floor
        d = np.minimum(d, points[:, 2] - scene.room_lo[2])
    return 1.0 - 0.35 * np.exp(-np.maximum(d, 0.0) / 0.4)


def shade_points(scene: Scene, face: Face, points: np.ndarray) -> np.ndarray:
    """Ambient plus softened Lambert point lights with distance falloff at face ``points``,
    darkened near room edges."""
    n = np.zeros(3)
    n[face.axis] = face.side
    shade = np.full(len(points), scene.ambient)
    r2 = scene.light_range**2
    gain = 2.0 / max(len(scene.lights), 1)
    for light, power in zip(scene.lights, scene.light_power, strict=True):
        d = light[None] - points
        dist2 = np.sum(d * d, axis=1)
        cos = np.maximum(d @ n, 0.0) / np.sqrt(dist2 + 1e-3 * r2)
        shade += gain * power * cos / (1.0 + dist2 / r2)
    return shade * corner_occlusion(scene, face, points)


@dataclass(frozen=True)
class TextureLayout:
    """Per-face texture-coordinate offsets (tiles) and the light-map density."""

    offset: np.ndarray  # (F, 2): s = u / tile + offset[:, 0], t = v / tile + offset[:, 1]
    texels_per_tile: float


@dataclass(frozen=True)
class Lightmaps:
    """Two-channel light-map image indexed by ``(s, t) * texels_per_tile``."""

    image: np.ndarray  # (H, W, 2) float32: brightness*shade, contrast*shade
    layout: TextureLayout


def layout_faces(scene: Scene, max_width: int = 30000, density: float = 8.0) -> TextureLayout:
    """Give every face a disjoint strip of texture coordinate ``s`` (keeping its random phase)."""
    spans = [(f.hi[0] - f.lo[0]) / f.tile_m for f in scene.faces]
    total = sum(spans) + len(spans) * (2 * _MARGIN_TEXELS + 2) / density
    k = min(density, max_width / max(total, 1e-9))
    margin = (_MARGIN_TEXELS + 1) / k
    offset = np.zeros((len(scene.faces), 2))
    start = margin
    for i, f in enumerate(scene.faces):
        phase_u, phase_v = f.offset
        s_lo = f.lo[0] / f.tile_m
        offset[i, 0] = np.ceil(start - s_lo - phase_u) + phase_u
        offset[i, 1] = np.ceil(margin - f.lo[1] / f.tile_m - phase_v) + phase_v
        start = s_lo + offset[i, 0] + spans[i] + 2 * margin
    return TextureLayout(offset, float(k))


def bake_lightmaps(scene: Scene, layout: TextureLayout) -> Lightmaps:
    """Shade every face's strip (points clamped to the face rectangle) into one image."""
    k = layout.texels_per_tile
    cols, rows = [], []
    for i, f in enumerate(scene.faces):
        s0 = f.lo[0] / f.tile_m + layout.offset[i, 0]
        s1 = f.hi[0] / f.tile_m + layout.offset[i, 0]
        t1 = f.hi[1] / f.tile_m + layout.offset[i, 1]
        cols.append((int(np.floor(s0 * k)) - 2, int(np.ceil(s1 * k)) + 3))
        rows.append(int(np.ceil(t1 * k)) + 3)
    width, height = max(c[1] for c in cols), max(rows)
    image = np.zeros((height, width, 2), np.float32)
    for i, f in enumerate(scene.faces):
        b, c = IN_PLANE[f.axis]
        xs = np.arange(cols[i][0], cols[i][1])
        ys = np.arange(0, rows[i])
        u = np.clip((xs / k - layout.offset[i, 0]) * f.tile_m, f.lo[0], f.hi[0])
        v = np.clip((ys / k - layout.offset[i, 1]) * f.tile_m, f.lo[1], f.hi[1])
        uu, vv = np.meshgrid(u, v)
        pts = np.zeros((uu.size, 3))
        pts[:, f.axis] = f.coord
        pts[:, b], pts[:, c] = uu.ravel(), vv.ravel()
        shade = shade_points(scene, f, pts).reshape(len(ys), len(xs))
        image[: len(ys), xs[0] : xs[-1] + 1, 0] = f.brightness * shade
        image[: len(ys), xs[0] : xs[-1] + 1, 1] = f.contrast * shade
    return Lightmaps(image, layout)
