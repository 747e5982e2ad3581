"""Vectorised ray casting of axis-aligned textured rectangles, with z-depth per pixel.

Each face is a plane ``x[axis] = c``; for the camera ray ``o + z * R_wc (x_n, y_n, 1)`` the hit
depth ``z`` (the camera z-depth) and the in-plane texture coordinates are ratios of linear forms
in the normalised pixel coordinates, evaluated by broadcasting over the face's screen bounding
box only (found by projecting its near-clipped outline). A z-buffer keeps the nearest hit.
Texels come from the mip-mapped atlas: trilinear filtering in one bilinear ``cv2.remap`` of the
2-channel atlas, with the level chosen from the pixel footprint on the surface (distance and
slant, evaluated on a 4x coarser grid). Light maps baked per face scale and shade the texels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from avio.data.synthetic.lighting import Lightmaps, bake_lightmaps, layout_faces
from avio.data.synthetic.scene import IN_PLANE, Scene
from avio.data.synthetic.textures import TextureAtlas
from avio.data.types import PinholeCamera

_LOD_STRIDE = 4  # the mip level is evaluated on this coarser pixel grid


@dataclass(frozen=True)
class Rendering:
    """Linear radiance image (grey levels, unclipped), z-depth (0 = no hit) and face ids."""

    image: np.ndarray  # (H, W) float32
    depth: np.ndarray  # (H, W) float32 metres, 0 where no surface was hit
    face: np.ndarray  # (H, W) int32, -1 where no surface was hit


def _clip_near(pc: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (N, 3) to z >= near."""
    out = []
    n = len(pc)
    for i in range(n):
        a, b = pc[i], pc[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


class Renderer:
    """Renders a :class:`Scene` through a pinhole camera; reusable across frames."""

    def __init__(
        self,
        scene: Scene,
        atlas: TextureAtlas,
        camera: PinholeCamera,
        near: float = 0.05,
        lightmaps: Lightmaps | None = None,
    ) -> None:
        self.scene, self.atlas, self.cam, self.near = scene, atlas, camera, near
        self.lightmaps = lightmaps or bake_lightmaps(scene, layout_faces(scene))
        w, h = camera.width, camera.height
        self.xn = ((np.arange(w) - camera.cx) / camera.fx).astype(np.float32)
        self.yn = ((np.arange(h) - camera.cy) / camera.fy).astype(np.float32)
        s = _LOD_STRIDE
        self._lr = (slice(s // 2, None, s), slice(s // 2, None, s))
        xl, yl = self.xn[self._lr[1]], self.yn[self._lr[0]]
        self._xl, self._yl = xl[None], yl[:, None]
        self._pnorm_lr = np.sqrt(xl[None] ** 2 + yl[:, None] ** 2 + 1.0).astype(np.float32)
        f = 0.5 * (camera.fx + camera.fy)
        faces = scene.faces
        self._inv_tile = np.array([1.0 / fc.tile_m for fc in faces])
        self._off = self.lightmaps.layout.offset
        self._lk = np.float32(self.lightmaps.layout.texels_per_tile)
        # Atlas column of each face's texture (-0.5: texel centres), 'no hit' reads column 0.
        tab = np.array([atlas.x_base[fc.texture] - 0.5 for fc in faces] + [0.0], np.float32)
        self._tab = tab
        # Coarse-grid per-face constants: normal axis, mip bias log2(texels per metre / f).
        self._axis = np.array([fc.axis for fc in faces] + [2], np.int64)
        self._lod_c = np.array([np.log2(atlas.size / (f * fc.tile_m)) for fc in faces] + [0.0],
                               np.float32)

    def _bbox(self, corners_w, R_wc, o) -> tuple[int, int, int, int] | None:
        """Screen rectangle (r0, r1, c0, c1) holding a face's visible part, or None."""
        pc = _clip_near((corners_w - o) @ R_wc, self.near)
        if len(pc) == 0:
            return None
        cam = self.cam
        x = cam.fx * pc[:, 0] / pc[:, 2] + cam.cx
        y = cam.fy * pc[:, 1] / pc[:, 2] + cam.cy
        c0 = max(int(np.floor(x.min())) - 1, 0)
        c1 = min(int(np.ceil(x.max())) + 2, cam.width)
        r0 = max(int(np.floor(y.min())) - 1, 0)
        r1 = min(int(np.ceil(y.max())) + 2, cam.height)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    def render(self, R_wc: np.ndarray, t_wc: np.ndarray) -> Rendering:
        """Render the camera with pose ``T_wc = (R_wc, t_wc)`` (camera to world)."""
        h, w = self.cam.height, self.cam.width
        nf = len(self.scene.faces)
        zbuf = np.full((h, w), np.inf, np.float32)
        fid = np.full((h, w), nf, np.int32)
        sbuf = np.zeros((h, w), np.float32)
        tbuf = np.zeros((h, w), np.float32)
        o = np.asarray(t_wc, np.float64)
        R = np.asarray(R_wc, np.float64)
        near = np.float32(self.near)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k, face in enumerate(self.scene.faces):
                a, (b, c) = face.axis, IN_PLANE[face.axis]
                K = face.coord - o[a]
                if face.side * -K <= 1e-9:  # camera behind the face's visible side
                    continue
                box = self._bbox(face.corners(), R, o)
                if box is None:
                    continue
                r0, r1, c0, c1 = box
                xs, ys = self.xn[c0:c1], self.yn[r0:r1]
                den = (float(R[a, 0]) * xs)[None] + (float(R[a, 1]) * ys + float(R[a, 2]))[:, None]
                z = np.float32(K) / den
                # Texture coordinate s = u / tile + off with u = o_b + z d_b and z = K / den:
                # s = z ((o_b / tile + off) den + K d_b / tile) / K, a linear form times z.
                it = self._inv_tile[k]
                ou, ov = self._off[k]
                cu = ((o[b] * it + ou) * R[a] + K * it * R[b]) / K
                cv = ((o[c] * it + ov) * R[a] + K * it * R[c]) / K
                su = (float(cu[0]) * xs)[None] + (float(cu[1]) * ys + float(cu[2]))[:, None]
                su *= z
                sv = (float(cv[0]) * xs)[None] + (float(cv[1]) * ys + float(cv[2]))[:, None]
                sv *= z
                zb = zbuf[r0:r1, c0:c1]
                m = (z > near) & (z < zb)
                if face.bounded:
                    m &= (su >= face.lo[0] * it + ou) & (su <= face.hi[0] * it + ou)
                    m &= (sv >= face.lo[1] * it + ov) & (sv <= face.hi[1] * it + ov)
                np.copyto(zb, z, where=m)
                np.copyto(fid[r0:r1, c0:c1], k, where=m)
                np.copyto(sbuf[r0:r1, c0:c1], su, where=m)
                np.copyto(tbuf[r0:r1, c0:c1], sv, where=m)
        hit = fid < nf
        depth = np.where(hit, zbuf, np.float32(0.0))
        if not hit.all():
            sbuf[~hit] = -1.0  # outside every light-map strip: black
        image = self._shade(R, depth, fid, sbuf, tbuf)
        fid[~hit] = -1
        return Rendering(image, depth, fid)

    def _mip(self, R, z, fid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-pixel (level size, level row, blend fraction), evaluated on the coarse grid."""
        at = self.atlas
        zl, fl = z[self._lr], fid[self._lr]
        Ra = R.astype(np.float32)[self._axis[fl]]  # (h, w, 3): row of R_wc along the normal
        den = Ra[..., 0] * self._xl + Ra[..., 1] * self._yl + Ra[..., 2]
        foot = zl * np.sqrt(self._pnorm_lr / np.maximum(np.abs(den), 1e-6))
        lod = np.log2(np.maximum(foot, 1e-6)) + self._lod_c[fl]
        np.clip(lod, 0.0, at.levels - 1, out=lod)
        l0 = lod.astype(np.int32)
        frac = (lod - l0).astype(np.float32)
        size0, row0 = at.level_size[l0], at.y_base[l0]
        full = (self.cam.width, self.cam.height)
        up = [cv2.resize(x, full, interpolation=cv2.INTER_NEAREST) for x in (size0, row0, frac)]
        return up[0], up[1], up[2]

    def _shade(self, R, z, fid, su, sv) -> np.ndarray:
        """Texture lookup (trilinear mip) and light-map shading of the resolved hits."""
        size0, row0, frac = self._mip(R, z, fid)
        xb = np.take(self._tab, fid)
        fu = su - np.floor(su)  # texture coordinates are positive: fractional part
        fv = sv - np.floor(sv)
        fu *= size0
        fu += xb
        fv *= size0
        fv += row0
        tex = cv2.remap(self.atlas.image, fu, fv, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        t0, t1 = tex[..., 0], tex[..., 1]
        t = t0 + frac * (t1 - t0)
        lx = su * self._lk
        ly = sv * self._lk
        light = cv2.remap(self.lightmaps.image, lx, ly, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return light[..., 0] + light[..., 1] * t
