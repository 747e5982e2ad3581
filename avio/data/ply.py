"""Point clouds as PLY files: binary little-endian x y z (float32) and red green blue (uchar).

The subset of PLY that Open3D, MeshLab and CloudCompare all read; written atomically, so a
crash never leaves half a map where a whole one was. ``read_ply`` reads back what
``write_ply`` writes (and the same vertex layout in ASCII), for tests and tools.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from avio.errors import ArgumentError, DataError
from avio.io_utils import atomic_path

VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray,
              comments: tuple[str, ...] = ()) -> Path:
    """Write points ``xyz`` (N,3) with colours ``rgb`` (N,3) uint8, or (N,) grey, to ``path``."""
    xyz = np.asarray(xyz, dtype=np.float64)
    rgb = np.asarray(rgb, dtype=np.uint8)
    if rgb.ndim == 1:
        rgb = np.repeat(rgb[:, None], 3, axis=1)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise ArgumentError(f"need xyz (N,3) and rgb (N,3) or (N,), got {xyz.shape} and "
                            f"{rgb.shape}")
    rows = np.empty(len(xyz), dtype=VERTEX)
    for k, name in enumerate("xyz"):
        rows[name] = xyz[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        rows[name] = rgb[:, k]
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments),
              f"element vertex {len(rows)}", "property float x", "property float y",
              "property float z", "property uchar red", "property uchar green",
              "property uchar blue", "end_header"]
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(("\n".join(header) + "\n").encode("ascii") + rows.tobytes())
    return path


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Points (N,3) float64 and colours (N,3) uint8 of a PLY in ``write_ply``'s vertex layout
    (binary little-endian or ASCII)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise DataError(path, "not a PLY file (no 'ply' ... 'end_header')")
    lines = data[:end].decode("ascii").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format ")), "")
    count = next((int(ln.split()[2]) for ln in lines if ln.startswith("element vertex ")), None)
    props = tuple(ln.split()[-1] for ln in lines if ln.startswith("property "))
    if count is None or props != VERTEX.names:
        raise DataError(path, f"expected vertices with {VERTEX.names}, got {props}")
    body = data[end + len(b"end_header\n"):]
    if fmt == "binary_little_endian":
        if len(body) < count * VERTEX.itemsize:
            raise DataError(path, f"truncated: {count} vertices announced")
        rows = np.frombuffer(body, dtype=VERTEX, count=count)
        xyz = np.stack([rows[n] for n in "xyz"], axis=1).astype(np.float64)
        rgb = np.stack([rows[n] for n in ("red", "green", "blue")], axis=1)
    elif fmt == "ascii":
        table = np.loadtxt(body.decode("ascii").splitlines(), ndmin=2)[:count]
        xyz, rgb = table[:, :3], table[:, 3:6].astype(np.uint8)
    else:
        raise DataError(path, f"unsupported PLY format {fmt!r}")
    return xyz, rgb
