"""Undistortion of images (and depth maps) to a pinhole camera, with an optional resize.

Choice of the new pinhole (same size as the raw image), in the spirit of OpenCV's ``alpha = 0``:
every output pixel maps inside the raw image, so undistorted frames have no black border that a
network or a photometric loss would have to mask (the price: the outer raw pixels are cropped).
Unlike ``cv2.getOptimalNewCameraMatrix(alpha=0)``, which scales x and y independently and moves
the principal point (on EuRoC cam0 it gives fx 356, fy 418: stretched pixels), we keep the raw
principal point and aspect ratio and use one focal scale ``s``: the smallest (widest field of
view) for which the whole output border maps inside the raw image, found by bisection. The
same rule serves radtan and equidistant (fisheye) models.

Maps are computed once; images are remapped bilinearly, depth with nearest neighbour (depth
must never be blended across discontinuities), then both are resized the same way when asked
(area or bilinear for images, exact nearest neighbour for depth; pixel-centre convention, as
``PinholeCamera.scaled``). Without distortion (all coefficients zero) the remap is skipped:
the undistortion is an exact identity and the camera keeps its intrinsics.
"""

from __future__ import annotations

import cv2
import numpy as np

from avio.data.calibration import CameraCalibration
from avio.data.types import PinholeCamera
from avio.errors import CalibrationError, ConfigError, ImageError


def _border_pixels(width: int, height: int) -> np.ndarray:
    """Every pixel centre on the image border, (N, 2)."""
    xs, ys = np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
    return np.concatenate(
        [
            np.stack([xs, np.zeros_like(xs)], 1),
            np.stack([xs, np.full_like(xs, height - 1)], 1),
            np.stack([np.zeros_like(ys), ys], 1),
            np.stack([np.full_like(ys, width - 1), ys], 1),
        ]
    )


def distort_normalized(calib: CameraCalibration, xy: np.ndarray) -> np.ndarray:
    """Raw pixel coordinates (N, 2) of normalised pinhole coordinates ``xy`` (N, 2)."""
    pts = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 1, 2)
    if calib.distortion_model == "radtan":
        obj = np.concatenate([pts[:, 0], np.ones((pts.shape[0], 1))], axis=1)
        uv, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), calib.K, calib.distortion)
    else:
        uv = cv2.fisheye.distortPoints(pts, calib.K, calib.distortion.reshape(4, 1))
    return uv.reshape(-1, 2)


def _inside(calib: CameraCalibration, border: np.ndarray, s: float) -> bool:
    xy = (border - [calib.cx, calib.cy]) / [s * calib.fx, s * calib.fy]
    uv = distort_normalized(calib, xy)
    w, h = calib.width - 1, calib.height - 1
    return bool(np.all((uv[:, 0] >= 0) & (uv[:, 0] <= w) & (uv[:, 1] >= 0) & (uv[:, 1] <= h)))


def focal_scale(calib: CameraCalibration, rtol: float = 1e-7) -> float:
    """Smallest focal scale s (new f = s * raw f) whose output border maps inside the raw image.

    Searched from s = 1 outwards (down while valid, up while not), then bisected; stepping
    from a valid scale avoids the fold-over of polynomial models far outside the image.
    """
    border = _border_pixels(calib.width, calib.height)
    lo, hi = 1.0, 1.0
    if _inside(calib, border, 1.0):
        while _inside(calib, border, lo / 1.25):
            lo /= 1.25
            if lo < 1e-3:
                raise CalibrationError(
                    calib.source, "distortion model has no bounded field of view"
                )
        lo, hi = lo / 1.25, lo
    else:
        while not _inside(calib, border, hi):
            hi *= 1.25
            if hi > 1e3:
                raise CalibrationError(
                    calib.source, "distortion maps no output border inside the image"
                )
        lo = hi / 1.25
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _inside(calib, border, mid) else (mid, hi)
    return hi


class Undistorter:
    """Maps raw frames of one calibrated camera to the undistorted (and resized) pinhole."""

    def __init__(self, calib: CameraCalibration, resize: tuple[int, int] | None = None) -> None:
        self.calib = calib
        self.is_identity = not calib.has_distortion
        if resize is not None:
            w, h = resize
            if int(w) != w or int(h) != h or w <= 0 or h <= 0:
                raise ConfigError(
                    f"resize must be two positive integers (width, height), got {resize}"
                )
            resize = (int(w), int(h))
        self.resize = None if resize == (calib.width, calib.height) else resize
        if self.is_identity:
            full = calib.pinhole
            self._maps = None
        else:
            sc = focal_scale(calib)
            full = PinholeCamera(
                sc * calib.fx, sc * calib.fy, calib.cx, calib.cy, calib.width, calib.height
            )
            K_new = full.K
            size = (calib.width, calib.height)
            if calib.distortion_model == "radtan":
                m1, m2 = cv2.initUndistortRectifyMap(
                    calib.K, calib.distortion, np.eye(3), K_new, size, cv2.CV_32FC1
                )
            else:
                m1, m2 = cv2.fisheye.initUndistortRectifyMap(
                    calib.K, calib.distortion.reshape(4, 1), np.eye(3), K_new, size, cv2.CV_32FC1
                )
            self._maps = (m1, m2)
        #: The camera that downstream code sees.
        self.camera: PinholeCamera = full if self.resize is None else full.scaled(*self.resize)

    def _check(self, array: np.ndarray, what: str, source: str) -> None:
        if array.shape[:2] != (self.calib.height, self.calib.width):
            raise ImageError(
                source,
                f"{what} is {array.shape[1]}x{array.shape[0]} but the calibration "
                f"({self.calib.source}) says {self.calib.width}x{self.calib.height}",
            )

    def image(self, image: np.ndarray, source: str = "<image>") -> np.ndarray:
        """Undistorted (bilinear) and resized (area when shrinking, bilinear otherwise) image."""
        self._check(image, "image", source)
        out = image
        if self._maps is not None:
            out = cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.resize is not None:
            shrink = self.resize[0] < self.calib.width
            out = cv2.resize(
                out, self.resize, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        return out

    def depth(self, depth: np.ndarray, source: str = "<depth>") -> np.ndarray:
        """Depth map through the same geometry with nearest-neighbour sampling (0 stays invalid)."""
        self._check(depth, "depth map", source)
        out = depth
        if self._maps is not None:
            out = cv2.remap(
                depth, *self._maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
        if self.resize is not None:
            out = cv2.resize(out, self.resize, interpolation=cv2.INTER_NEAREST_EXACT)
        return out
