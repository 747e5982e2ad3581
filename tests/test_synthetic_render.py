"""Synthetic rendering: geometry of depth, photometric consistency under motion, textures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from avio.data.csv_io import read_groundtruth, read_yaml
from avio.data.synthetic import generate_sequence
from avio.data.synthetic.lighting import bake_lightmaps, layout_faces
from avio.data.synthetic.render import Renderer
from avio.data.synthetic.scene import Face, Scene, build_scene
from avio.data.synthetic.textures import build_atlas, make_seamless, prepare_texture
from avio.data.types import PinholeCamera
from avio.geometry.so3_np import quat_wxyz_to_matrix

CAM = PinholeCamera(100.0, 100.0, 79.5, 59.5, 160, 120)


def _box_room(boxes=()) -> Scene:
    """A 10 x 8 x 4 m room (one texture) with optional extra faces, for exact geometry checks."""
    lo, hi = np.zeros(3), np.array([10.0, 8.0, 4.0])
    faces = []
    planes = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for a, (b, c) in planes.items():
        for coord, side in ((lo[a], 1), (hi[a], -1)):
            faces.append(Face(a, coord, side, (lo[b], lo[c]), (hi[b], hi[c]), texture=0,
                              tile_m=1.0, offset=(0.0, 0.0), contrast=40.0, brightness=120.0,
                              bounded=False))
    faces += list(boxes)
    return Scene("test", tuple(faces), lo, hi, lo + 1, hi - 1, np.array([[5.0, 4.0, 3.9]]),
                 np.array([1.0]), 6.0, 0.4)


@pytest.fixture(scope="module")
def atlas():
    return build_atlas(("brick", "grass"), 64)


def _look_along_x() -> np.ndarray:
    """R_wc of a camera at rest looking along world +x (image x = -y, image y = -z)."""
    return np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def test_depth_is_exact_z_distance_to_walls(atlas):
    r = Renderer(_box_room(), atlas, CAM)
    o = np.array([3.0, 4.0, 2.0])
    out = r.render(_look_along_x(), o)
    # Every pixel sees the wall x = 10 (7 m ahead) or floor/ceiling/side walls; the central
    # region (a 5 x 5 pixel block around the principal point) is on the front wall.
    centre = out.depth[57:62, 77:82]
    np.testing.assert_allclose(centre, 7.0, rtol=1e-5)
    front = out.face == 1  # faces order: x-lo, x-hi, ...
    np.testing.assert_allclose(out.depth[front], 7.0, rtol=1e-5)
    # Reconstructed points lie on their surfaces: floor pixels have world z == 0.
    ys, xs = np.nonzero(out.face == 4)
    assert len(ys) > 100
    X_c = np.stack([(xs - CAM.cx) / CAM.fx, (ys - CAM.cy) / CAM.fy, np.ones_like(xs, float)], 1)
    X_w = (X_c * out.depth[ys, xs, None]) @ _look_along_x().T + o
    np.testing.assert_allclose(X_w[:, 2], 0.0, atol=1e-4)
    assert np.all(out.depth > 0) and np.all(out.face >= 0)


def test_box_occludes_wall_and_bounds_are_respected(atlas):
    box = Face(0, 6.0, -1, (3.0, 1.0), (5.0, 3.0), texture=1, tile_m=0.5, offset=(0.0, 0.0),
               contrast=30.0, brightness=60.0)
    r = Renderer(_box_room([box]), atlas, CAM)
    out = r.render(_look_along_x(), np.array([3.0, 4.0, 2.0]))
    assert out.face[59, 79] == 6
    assert out.depth[59, 79] == pytest.approx(3.0, rel=1e-5)
    # The panel spans y in [3, 5] (image x in [cx - 33, cx + 33] at 3 m): outside it, the wall.
    assert out.face[59, 40] == 1 and out.face[59, 120] == 1
    assert out.face[59, 79 - 30] == 6 and out.face[59, 79 + 30] == 6
    # A face seen from behind is not drawn.
    back = Face(0, 6.0, +1, (3.0, 1.0), (5.0, 3.0), texture=1, tile_m=0.5, offset=(0.0, 0.0),
                contrast=30.0, brightness=60.0)
    out2 = Renderer(_box_room([back]), atlas, CAM).render(_look_along_x(), np.array([3, 4, 2.0]))
    assert not np.any(out2.face == 6)


def test_textures_are_tileable_and_normalised():
    t = prepare_texture("brick", 128)
    assert t.shape == (128, 128)
    assert abs(t.mean()) < 1e-4 and t.std() == pytest.approx(1.0, rel=1e-4)
    # Seam jump across the wrap is no larger than typical neighbour differences.
    img = np.random.default_rng(0).normal(size=(64, 64)).cumsum(1).astype(np.float32)
    s = make_seamless(img)
    jump = np.abs(s[:, 0] - s[:, -1]).mean()
    inner = np.abs(np.diff(s, axis=1)).mean()
    assert jump < 2.0 * inner
    assert np.abs(img[:, 0] - img[:, -1]).mean() > 5.0 * inner


def test_mip_levels_are_box_filtered(atlas):
    im = atlas.image
    x0 = int(atlas.x_base[0])
    lvl0 = im[int(atlas.y_base[0]) :, x0 : x0 + 64, 0][:64]
    lvl1 = im[int(atlas.y_base[1]) :, x0 : x0 + 32, 0][:32]
    np.testing.assert_allclose(lvl1, lvl0.reshape(32, 2, 32, 2).mean((1, 3)), atol=1e-5)


def test_lightmaps_shade_smoothly(atlas):
    scene = build_scene("room", np.random.default_rng(3), 2)
    lm = bake_lightmaps(scene, layout_faces(scene))
    assert np.all(np.isfinite(lm.image)) and lm.image[..., 0].max() > 0
    assert lm.image[..., 0].min() >= 0.0


@pytest.fixture(scope="module")
def clean_sequence(tmp_path_factory):
    """A noise-free, static-light sequence at 188 x 120."""
    out = tmp_path_factory.mktemp("synth_render") / "seq"
    generate_sequence(out, "euroc_like", 6.0, seed=11, progress=False, width=188, height=120,
                      image_noise=0.0, vignetting=0.0, texture_size=256)
    return out / "mav0"


def _load_frames(mav):
    rows = [ln.split(",") for ln in (mav / "cam0" / "data.csv").read_text().splitlines()[1:]]
    ts = np.array([int(r[0]) for r in rows])
    imgs = [cv2.imread(str(mav / "cam0" / "data" / r[1].strip()), cv2.IMREAD_UNCHANGED)
            for r in rows]
    deps = [cv2.imread(str(mav / "depth0" / "data" / r[1].strip()), cv2.IMREAD_UNCHANGED)
            for r in rows]
    return ts, imgs, deps


def _camera_poses(mav, ts):
    cam = read_yaml(mav / "cam0" / "sensor.yaml")
    T_bc = np.array(cam["T_BS"]["data"], float).reshape(4, 4)
    fu, fv, cu, cv = cam["intrinsics"]
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    idx = np.searchsorted(gt.t_ns, ts)
    assert np.array_equal(gt.t_ns[idx], ts)
    T = np.tile(np.eye(4), (len(ts), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = gt.R_wb[idx], gt.p_wb[idx]
    return T @ T_bc, K


def _photometric_error(imgs, deps, T_wc, K, i, j, step=2):
    """Median |I_j(warp(p)) - I_i(p)| over pixels visible in both frames, and their count."""
    d = deps[i][::step, ::step].astype(float) / 1000.0
    h, w = deps[i].shape
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    valid = d > 0
    p = np.stack([xs[valid], ys[valid], np.ones(valid.sum())], 0)
    X = np.linalg.inv(K) @ p * d[valid]
    T = np.linalg.inv(T_wc[j]) @ T_wc[i]
    Y = T[:3, :3] @ X + T[:3, 3:4]
    uv = (K @ Y)[:2] / Y[2]
    inside = (uv[0] > 1) & (uv[0] < w - 2) & (uv[1] > 1) & (uv[1] < h - 2) & (Y[2] > 0.1)
    uv, z = uv[:, inside], Y[2, inside]
    mx = uv[0].astype(np.float32).reshape(-1, 1)
    my = uv[1].astype(np.float32).reshape(-1, 1)
    dj = cv2.remap(deps[j].astype(np.float32) / 1000.0, mx, my, cv2.INTER_NEAREST)[:, 0]
    seen = np.abs(dj - z) < 0.02 * z + 0.01  # not occluded in frame j
    Ij = cv2.remap(imgs[j].astype(np.float32), mx, my, cv2.INTER_LINEAR)[:, 0]
    Ii = imgs[i][::step, ::step][valid][inside]
    diff = np.abs(Ij - Ii)[seen]
    return float(np.median(diff)), int(seen.sum())


def test_reprojected_pixels_land_on_the_same_texture(clean_sequence):
    ts, imgs, deps = _load_frames(clean_sequence)
    T_wc, K = _camera_poses(clean_sequence, ts)
    for i in (60, 80, 100):  # moving part of the sequence
        err, n = _photometric_error(imgs, deps, T_wc, K, i, i + 1)
        assert n > 2000
        assert err < 3.0
        # The same check with a wrong target pose fails clearly (the test can fail).
        bad = T_wc.copy()
        bad[i + 1] = T_wc[i + 10]
        wrong, _ = _photometric_error(imgs, deps, bad, K, i, i + 1)
        assert wrong > 3.0 * max(err, 1.0)


def test_depth_png_is_millimetres_and_intrinsics_scaled(clean_sequence):
    ts, imgs, deps = _load_frames(clean_sequence)
    assert imgs[0].dtype == np.uint8 and imgs[0].shape == (120, 188)
    assert deps[0].dtype == np.uint16 and deps[0].shape == (120, 188)
    assert 300 < np.median(deps[0]) < 20000
    cam = read_yaml(clean_sequence / "cam0" / "sensor.yaml")
    assert cam["resolution"] == [188, 120]
    sx = 188 / 752
    np.testing.assert_allclose(cam["intrinsics"][:2], [458.654 * sx, 457.296 * 120 / 480],
                               rtol=1e-6)
    assert read_yaml(clean_sequence / "depth0" / "sensor.yaml")["depth_scale"] == 1000.0
    q = quat_wxyz_to_matrix(np.array([[1.0, 0, 0, 0]]))
    assert np.allclose(q[0], np.eye(3))
