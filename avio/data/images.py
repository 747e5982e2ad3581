"""Image files and raw frames to the grey uint8 that every frame source returns."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from avio.errors import ImageError


def to_gray8(image: np.ndarray, source: str | Path) -> np.ndarray:
    """Grayscale uint8 from gray/BGR(A) uint8 or uint16 (16-bit scaled by 1/256, as TUM-VI)."""
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(image, code)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ImageError(source, f"expected a grayscale or colour image, got shape {image.shape}")
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    if image.dtype != np.uint8:
        raise ImageError(source, f"unsupported pixel type {image.dtype} (need 8 or 16 bit)")
    return np.ascontiguousarray(image)


def read_png(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """An image file through OpenCV, or an ImageError saying it is missing or corrupt."""
    if not path.is_file():
        raise ImageError(path, "image file not found")
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise ImageError(path, f"unreadable ({exc.strerror})") from None
    image = cv2.imdecode(buf, flags) if buf.size else None
    if image is None:
        raise ImageError(path, "corrupt or not an image (OpenCV could not decode it)")
    return image
