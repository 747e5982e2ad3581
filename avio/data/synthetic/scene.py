"""Box-shaped 3-D scenes: a closed room (hall, corridor) of textured axis-aligned rectangles.

A scene is a list of :class:`Face` (axis-aligned textured rectangles, each visible from one
side), a few point lights, and the *free box*: the region where the camera may fly, kept clear
of walls and furniture by a margin, so that a trajectory inside it never leaves the scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avio.errors import ConfigError

IN_PLANE = ((1, 2), (0, 2), (0, 1))  # the two in-plane world axes (u, v) of a face normal to axis
SCENES = ("room", "hall", "corridor", "random")


@dataclass(frozen=True)
class Face:
    """Axis-aligned textured rectangle ``x[axis] == coord``, seen from the ``side`` (+1/-1) half.

    ``lo``/``hi`` bound the in-plane coordinates (u, v) = world axes ``IN_PLANE[axis]``.
    ``bounded`` is False for the walls of the convex room: seen from inside, the nearest wall
    plane is always hit within its rectangle, so the renderer may skip the bounds test.
    """

    axis: int
    coord: float
    side: int
    lo: tuple[float, float]
    hi: tuple[float, float]
    texture: int
    tile_m: float  # metres per texture repeat
    offset: tuple[float, float]  # texture offset, in tiles
    contrast: float  # grey levels per texture std
    brightness: float  # mean grey level (albedo) before shading
    bounded: bool = True

    def corners(self) -> np.ndarray:
        """(4, 3) world corners, in order around the rectangle."""
        a, (b, c) = self.axis, IN_PLANE[self.axis]
        out = np.zeros((4, 3))
        out[:, a] = self.coord
        out[:, b] = [self.lo[0], self.hi[0], self.hi[0], self.lo[0]]
        out[:, c] = [self.lo[1], self.lo[1], self.hi[1], self.hi[1]]
        return out


@dataclass(frozen=True)
class Scene:
    """Faces, lights and the camera's free box of one synthetic environment."""

    name: str
    faces: tuple[Face, ...]
    room_lo: np.ndarray  # (3,) inner bounds of the enclosing room
    room_hi: np.ndarray
    free_lo: np.ndarray  # (3,) region the body may occupy
    free_hi: np.ndarray
    lights: np.ndarray  # (L, 3) point light positions
    light_power: np.ndarray  # (L,)
    light_range: float  # metres at which a light's falloff halves
    ambient: float
    view_yaw: float | None = None  # preferred camera heading (corridors), None: any
    boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


class _FaceMaker:
    """Draws per-surface texture, scale, contrast and brightness from one random generator."""

    def __init__(self, rng: np.random.Generator, n_textures: int, contrast_scale: float) -> None:
        self.rng, self.n, self.cs = rng, n_textures, contrast_scale
        self.tile_scale = 1.0  # larger spaces get larger texture repeats
        self.order = list(rng.permutation(n_textures))

    def _texture(self) -> int:
        if not self.order:
            self.order = list(self.rng.permutation(self.n))
        return int(self.order.pop())

    def __call__(self, axis, coord, side, lo, hi, bounded=True, tile=(0.8, 2.5)) -> Face:
        r = self.rng
        return Face(
            axis=axis, coord=float(coord), side=int(side),
            lo=(float(lo[0]), float(lo[1])), hi=(float(hi[0]), float(hi[1])),
            texture=self._texture(),
            tile_m=float(np.exp(r.uniform(np.log(tile[0]), np.log(tile[1])))) * self.tile_scale,
            offset=(float(r.uniform()), float(r.uniform())),
            contrast=float(r.uniform(30.0, 60.0) * self.cs),
            brightness=float(r.uniform(80.0, 170.0)),
            bounded=bounded,
        )


def _room_walls(mk: _FaceMaker, lo: np.ndarray, hi: np.ndarray) -> list[Face]:
    """The six inward-facing walls of the box [lo, hi] (floor, ceiling included)."""
    faces = []
    for a in range(3):
        b, c = IN_PLANE[a]
        plo, phi = (lo[b], lo[c]), (hi[b], hi[c])
        tile = (0.8, 3.0) if a == 2 else (0.6, 3.0)
        faces.append(mk(a, lo[a], +1, plo, phi, bounded=False, tile=tile))
        faces.append(mk(a, hi[a], -1, plo, phi, bounded=False, tile=tile))
    return faces


def _box_faces(mk: _FaceMaker, lo: np.ndarray, hi: np.ndarray, floor: float) -> list[Face]:
    """Outward faces of an axis-aligned box (no bottom face when it stands on the floor)."""
    faces = []
    for a in range(3):
        b, c = IN_PLANE[a]
        plo, phi = (lo[b], lo[c]), (hi[b], hi[c])
        if not (a == 2 and abs(lo[2] - floor) < 1e-9):
            faces.append(mk(a, lo[a], -1, plo, phi, tile=(0.3, 1.0)))
        faces.append(mk(a, hi[a], +1, plo, phi, tile=(0.3, 1.0)))
    return faces


def _posters(mk: _FaceMaker, rng, lo, hi, count: int) -> list[Face]:
    """Flat panels 1 cm in front of the vertical walls, for texture variety."""
    faces = []
    for _ in range(count):
        a = int(rng.integers(0, 2))
        side = int(rng.choice([-1, 1]))
        coord = lo[a] + 0.01 if side > 0 else hi[a] - 0.01
        b = IN_PLANE[a][0]
        w = rng.uniform(0.6, 2.0)
        h = rng.uniform(0.5, 1.5)
        u0 = rng.uniform(lo[b] + 0.2, max(lo[b] + 0.3, hi[b] - w - 0.2))
        v0 = rng.uniform(lo[2] + 0.5, max(lo[2] + 0.6, hi[2] - h - 0.2))
        faces.append(mk(a, coord, side, (u0, v0), (u0 + w, v0 + h), tile=(0.3, 1.0)))
    return faces


def _overlaps(lo, hi, boxes, gap: float) -> bool:
    return any(np.all(lo < bh + gap) and np.all(hi > bl - gap) for bl, bh in boxes)


def _furniture(rng, room_lo, room_hi, free_lo, free_hi, count, size, low_count, low_height):
    """Boxes in the strip between the free box and the walls, plus low boxes under the free box."""
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    tries = 0
    while len(boxes) < count and tries < 200:
        tries += 1
        ext = np.array([rng.uniform(*size), rng.uniform(*size), rng.uniform(0.4, 2.2)])
        lo = np.array([rng.uniform(room_lo[0], room_hi[0] - ext[0]),
                       rng.uniform(room_lo[1], room_hi[1] - ext[1]), room_lo[2]])
        hi = lo + ext
        hi[2] = min(hi[2], room_hi[2])
        clear_xy = np.any(hi[:2] < free_lo[:2] - 0.4) or np.any(lo[:2] > free_hi[:2] + 0.4)
        if clear_xy and not _overlaps(lo, hi, boxes, 0.1):
            boxes.append((lo, hi))
    placed = 0
    while placed < low_count and tries < 400:
        tries += 1
        ext = np.array([rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.2), low_height])
        lo = np.array([rng.uniform(room_lo[0], room_hi[0] - ext[0]),
                       rng.uniform(room_lo[1], room_hi[1] - ext[1]), room_lo[2]])
        hi = lo + ext
        if not _overlaps(lo, hi, boxes, 0.1):
            boxes.append((lo, hi))
            placed += 1
    return boxes


def build_scene(
    kind: str, rng: np.random.Generator, n_textures: int, contrast_scale: float = 1.0
) -> Scene:
    """Random scene of the given kind ("room", "hall", "corridor" or "random")."""
    if kind not in SCENES:
        raise ConfigError(f"unknown scene {kind!r}; choose from {SCENES}")
    mk = _FaceMaker(rng, n_textures, contrast_scale)
    view_yaw = None
    if kind == "random":  # anything from a small office to a hall
        dims = np.array([rng.uniform(5.0, 20.0), rng.uniform(4.0, 14.0), rng.uniform(2.5, 6.0)])
        m = 0.15 * min(dims[0], dims[1]) + 0.6
        margin = np.array([m, m, 0.0])
        z_free = (0.9, min(dims[2] - 0.7, 3.5))
        n_box, box_size = int(rng.integers(3, 12)), (0.4, 0.3 * m + 0.8)
        n_low, n_poster = int(rng.integers(0, 5)), int(rng.integers(4, 14))
        lights_xy = [tuple(rng.uniform(0.15, 0.85, 2)) for _ in range(int(rng.integers(1, 4)))]
    elif kind == "room":
        dims = np.array([8.0, 6.0, 3.0]) * rng.uniform(0.85, 1.2, 3)
        margin = np.array([1.3, 1.3, 0.0])
        z_free = (0.9, dims[2] - 0.7)
        n_box, box_size, n_low, n_poster = 6, (0.5, 1.2), 3, 6
        lights_xy = [(0.3, 0.35), (0.7, 0.65)]
    elif kind == "hall":
        dims = np.array([20.0, 14.0, 7.0]) * rng.uniform(0.85, 1.15, 3)
        margin = np.array([3.0, 3.0, 0.0])
        z_free = (1.2, 3.5)
        n_box, box_size, n_low, n_poster = 10, (1.0, 3.0), 4, 10
        lights_xy = [(0.25, 0.3), (0.75, 0.3), (0.5, 0.75)]
    else:  # corridor
        dims = np.array([30.0, 3.0, 2.8]) * np.array([rng.uniform(0.8, 1.2), 1.0, 1.0])
        dims[1] *= rng.uniform(0.9, 1.3)
        margin = np.array([2.0, 0.0, 0.0])
        z_free = (0.9, dims[2] - 0.7)
        n_box, box_size, n_low, n_poster = 8, (0.3, 0.5), 0, 12
        lights_xy = [(1 / 6, 0.5), (0.5, 0.5), (5 / 6, 0.5)]
        view_yaw = float(rng.choice([0.0, np.pi]))
    room_lo, room_hi = np.zeros(3), dims
    mk.tile_scale = float(np.clip(np.sqrt(dims[0] * dims[1] / 48.0), 1.0, 2.0))
    free_lo = np.array([margin[0], margin[1], z_free[0]])
    free_hi = np.array([dims[0] - margin[0], dims[1] - margin[1], z_free[1]])
    if kind == "corridor":
        free_lo[1], free_hi[1] = 1.0, dims[1] - 1.0
    faces = _room_walls(mk, room_lo, room_hi)
    low_h = max(0.2, free_lo[2] - 0.5)
    boxes = _furniture(rng, room_lo, room_hi, free_lo, free_hi, n_box, box_size, n_low, low_h)
    for lo, hi in boxes:
        faces += _box_faces(mk, lo, hi, room_lo[2])
    faces += _posters(mk, rng, room_lo, room_hi, n_poster)
    lights = np.array([[fx * dims[0], fy * dims[1], dims[2] - 0.15] for fx, fy in lights_xy])
    return Scene(
        name=kind, faces=tuple(faces), room_lo=room_lo, room_hi=room_hi,
        free_lo=free_lo, free_hi=free_hi, lights=lights,
        light_power=np.full(len(lights), 1.0), light_range=float(dims[2] * 1.5),
        ambient=0.3, view_yaw=view_yaw, boxes=boxes,
    )
