"""Undistortion: exact identity without distortion, correct geometry for radtan and fisheye,
no invalid output pixels, resize with scaled intrinsics, nearest-neighbour depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.calibration import CameraCalibration
from avio.data.undistort import Undistorter, distort_normalized, focal_scale
from avio.errors import ConfigError, ImageError

EUROC_D = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
TUMVI_D = [0.0034823894022493434, 0.0007150348452162257, -0.0020532361418706202,
           0.00020293673591811182]  # fmt: skip


def calib(model: str, dist: list[float], w: int = 752, h: int = 480) -> CameraCalibration:
    if model == "radtan":
        intr = (458.654 * w / 752, 457.296 * w / 752, 367.215 * w / 752, 248.375 * h / 480)
    else:
        intr = (190.978 * w / 512, 190.973 * w / 512, 254.932 * w / 512, 256.897 * h / 512)
    return CameraCalibration(*intr, w, h, model, np.asarray(dist, float), np.eye(4), 20.0,
                             Path("test.yaml"))  # fmt: skip


def raw_pattern(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A smooth intensity field over raw pixel coordinates."""
    return 127.5 + 100.0 * np.sin(0.11 * u + 1.0) * np.cos(0.07 * v - 0.5)


def distort_by_hand(c: CameraCalibration, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Raw pixels of normalised pinhole coordinates, from the models' formulas (not OpenCV)."""
    k = c.distortion
    r2 = x * x + y * y
    if c.distortion_model == "radtan":
        radial = 1 + k[0] * r2 + k[1] * r2 * r2
        xd = x * radial + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x)
        yd = y * radial + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y
    else:
        r = np.sqrt(r2)
        th = np.arctan(r)
        thd = th * (1 + k[0] * th**2 + k[1] * th**4 + k[2] * th**6 + k[3] * th**8)
        f = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        xd, yd = x * f, y * f
    return np.stack([c.fx * xd + c.cx, c.fy * yd + c.cy], -1)


@pytest.mark.parametrize(
    ("model", "dist", "size"),
    [("radtan", EUROC_D, (376, 240)), ("equidistant", TUMVI_D, (256, 256))],
)
def test_undistorted_pixel_shows_the_raw_pixel_of_its_ray(model: str, dist: list[float], size):
    c = calib(model, dist, *size)
    u, v = np.meshgrid(np.arange(c.width, dtype=np.float64), np.arange(c.height, dtype=np.float64))
    und = Undistorter(c)
    out = und.image(raw_pattern(u, v).astype(np.float32))
    cam = und.camera
    assert cam.fx / cam.fy == pytest.approx(c.fx / c.fy)  # square pixels kept
    assert (cam.cx, cam.cy) == (c.cx, c.cy)
    raw_uv = distort_by_hand(c, (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy)
    expected = raw_pattern(raw_uv[..., 0], raw_uv[..., 1])
    err = np.abs(out - expected)  # bilinear interpolation of a smooth field: well under a level
    assert err.max() < 0.5
    # and a model-free sanity check: the undistorted centre pixel is the raw centre pixel
    iy, ix = int(round(c.cy)), int(round(c.cx))
    assert abs(out[iy, ix] - raw_pattern(u, v)[iy, ix]) < 0.5


@pytest.mark.parametrize(("model", "dist"), [("radtan", EUROC_D), ("equidistant", TUMVI_D)])
def test_alpha0_every_output_pixel_is_valid_and_scale_is_tight(model, dist) -> None:
    c = calib(model, dist, 188, 120)
    und = Undistorter(c)
    m1, m2 = und._maps
    assert m1.min() >= 0 and m1.max() <= c.width - 1
    assert m2.min() >= 0 and m2.max() <= c.height - 1
    s = focal_scale(c)
    # 0.1 % more field of view pushes some border pixel outside the raw image
    u = np.array([[0.0, c.cy], [c.width - 1.0, c.cy], [c.cx, 0.0], [c.cx, c.height - 1.0],
                  [0.0, 0.0], [c.width - 1.0, c.height - 1.0]])  # fmt: skip
    wide = distort_normalized(c, (u - [c.cx, c.cy]) / [0.999 * s * c.fx, 0.999 * s * c.fy])
    inside = (wide[:, 0] >= 0) & (wide[:, 0] <= c.width - 1)
    inside &= (wide[:, 1] >= 0) & (wide[:, 1] <= c.height - 1)
    assert not inside.all()


def test_zero_distortion_is_an_exact_identity() -> None:
    c = calib("radtan", [0.0, 0.0, 0.0, 0.0], 64, 48)
    und = Undistorter(c)
    assert und.is_identity and und.camera == c.pinhole
    img = np.random.default_rng(0).integers(0, 256, (48, 64), dtype=np.uint8)
    depth = np.random.default_rng(1).uniform(0.5, 5, (48, 64)).astype(np.float32)
    assert und.image(img) is img and und.depth(depth) is depth


@settings(max_examples=20, deadline=None)
@given(st.integers(8, 200), st.integers(8, 200))
def test_resize_scales_intrinsics_and_keeps_depth_values(w: int, h: int) -> None:
    c = calib("radtan", EUROC_D, 96, 64)
    full = Undistorter(c).camera
    und = Undistorter(c, resize=(w, h))
    assert und.camera == full.scaled(w, h)
    img = np.random.default_rng(w).integers(0, 256, (64, 96), dtype=np.uint8)
    assert und.image(img).shape == (h, w) and und.image(img).dtype == np.uint8
    depth = np.random.default_rng(h).choice([0.0, 1.5, 3.25, 7.0], size=(64, 96)).astype(np.float32)
    out = und.depth(depth)
    assert out.shape == (h, w) and out.dtype == np.float32
    assert set(np.unique(out)) <= {0.0, 1.5, 3.25, 7.0}  # never blended


def test_depth_follows_the_image_geometry() -> None:
    """A blocky image and the same blocks as depth land on the same pixels (identity + resize)."""
    c = calib("radtan", [0.0] * 4, 96, 64)
    blocks = np.kron(np.arange(64, dtype=np.uint8).reshape(8, 8), np.ones((8, 12), np.uint8))
    und = Undistorter(c, resize=(48, 32))
    img = und.image(blocks * 3)
    depth = und.depth(blocks.astype(np.float32))
    np.testing.assert_array_equal(img, (depth * 3).astype(np.uint8))


def test_wrong_image_size_and_bad_resize() -> None:
    und = Undistorter(calib("radtan", EUROC_D, 64, 48))
    with pytest.raises(ImageError, match="64x48"):
        und.image(np.zeros((48, 65), np.uint8), "frame.png")
    with pytest.raises(ConfigError):
        Undistorter(calib("radtan", EUROC_D, 64, 48), resize=(0, 10))
