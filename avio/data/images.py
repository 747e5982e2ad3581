"""Image files and raw frames to the grey uint8 that every frame source returns."""

from __future__ import annotations

import struct
import zlib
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


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_image_file(path: Path) -> tuple[str | None, tuple[int, int] | None]:
    """(problem or None, (width, height) or None) of an image file, without decoding it.

    A PNG is walked chunk by chunk with its checksums (missing, truncated or corrupt files are
    found at opening, under 1 ms per EuRoC frame); other formats are only checked to exist and
    be non-empty (a decoding error then surfaces when the frame is read).
    """
    if not path.is_file():
        return ("image file not found" if not path.exists() else "not a file"), None
    try:
        data = memoryview(path.read_bytes())
    except OSError as exc:
        return f"unreadable ({exc.strerror})", None
    if path.suffix.lower() != ".png":
        return ("empty file" if not data else None), None
    if bytes(data[:8]) != PNG_SIGNATURE:
        return "corrupt or not a PNG (bad signature)", None
    return _walk_png(data)


def _walk_png(data: memoryview) -> tuple[str | None, tuple[int, int] | None]:
    """Chunk walk of :func:`check_image_file`: the first problem and the IHDR size."""
    pos, size = 8, None
    while pos + 12 <= len(data):
        (length,) = struct.unpack_from(">I", data, pos)
        kind = bytes(data[pos + 4 : pos + 8])
        end = pos + 12 + length
        if end > len(data):
            return "truncated (a chunk runs past the end of the file)", size
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if zlib.crc32(data[pos + 4 : end - 4]) != crc:
            return f"corrupt ({kind.decode('latin-1')} chunk checksum mismatch)", size
        if kind == b"IHDR" and length >= 8:
            size = struct.unpack_from(">II", data, pos + 8)
        if kind == b"IEND":
            return None, size
        pos = end
    return "truncated (no IEND chunk)", size
