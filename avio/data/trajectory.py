"""Trajectories in TUM format (``t tx ty tz qx qy qz qw``, t in seconds), written atomically.

Times are written with nine decimals from the integer nanoseconds and parsed back from the
text (not through a float), so a write-read round trip keeps every timestamp exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avio.data.types import GroundTruth
from avio.errors import ArgumentError, DataError
from avio.geometry.so3_np import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from avio.io_utils import atomic_write_text


@dataclass(frozen=True)
class Trajectory:
    """Timed body poses in the world frame (estimates or ground truth)."""

    t_ns: np.ndarray  # (N,) int64
    p_wb: np.ndarray  # (N, 3)
    R_wb: np.ndarray  # (N, 3, 3)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def from_groundtruth(cls, gt: GroundTruth) -> Trajectory:
        """The poses of a ground-truth record."""
        return cls(gt.t_ns, gt.p_wb, gt.R_wb)


def check_poses(t_ns: np.ndarray, p: np.ndarray, R: np.ndarray | None) -> None:
    """ValueError unless t (N,), p (N, 3) and R (N, 3, 3) (or None) agree, t increasing."""
    t_ns, p = np.asarray(t_ns), np.asarray(p)
    n = t_ns.shape[0] if t_ns.ndim == 1 else -1
    if n < 0 or p.shape != (n, 3) or (R is not None and np.shape(R) != (n, 3, 3)):
        raise ArgumentError(
            f"need t (N,), p (N, 3), R (N, 3, 3); got {t_ns.shape}, {p.shape}, "
            f"{None if R is None else np.shape(R)}"
        )
    if n > 1 and np.any(np.diff(t_ns) <= 0):
        raise ArgumentError("timestamps must be strictly increasing")


def _format_time(t_ns: int) -> str:
    sign = "-" if t_ns < 0 else ""
    sec, ns = divmod(abs(int(t_ns)), 1_000_000_000)
    return f"{sign}{sec}.{ns:09d}"


def _parse_time(text: str) -> int:
    """Seconds as text to integer nanoseconds without float rounding (exponents via float)."""
    if "e" in text.lower():
        return int(round(float(text) * 1e9))
    sign = -1 if text.startswith("-") else 1
    whole, _, frac = text.lstrip("+-").partition(".")
    frac = (frac + "000000000")[:9]
    return sign * (int(whole or "0") * 1_000_000_000 + int(frac))


def write_tum(path: str | Path, t_ns: np.ndarray, p: np.ndarray, R: np.ndarray) -> Path:
    """Write poses as a TUM trajectory (temp file in the same folder, then ``os.replace``)."""
    path = Path(path)
    check_poses(t_ns, p, R)
    q = matrix_to_quat_wxyz(np.asarray(R, dtype=np.float64)) if len(t_ns) else np.zeros((0, 4))
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ti, pi, qi in zip(
        np.asarray(t_ns).tolist(), np.asarray(p, dtype=np.float64), q, strict=True
    ):
        vals = " ".join(f"{v:.9f}" for v in (*pi, qi[1], qi[2], qi[3], qi[0]))
        lines.append(f"{_format_time(ti)} {vals}")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def read_tum(path: str | Path) -> Trajectory:
    """A TUM trajectory file, or a DataError naming the file and the bad line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file not found")
    t, rows = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise DataError(path, f"line {lineno}: expected 8 values, got {len(parts)}")
        try:
            t.append(_parse_time(parts[0]))
            rows.append([float(x) for x in parts[1:]])
        except ValueError:
            raise DataError(path, f"line {lineno}: non-numeric value") from None
    if not t:
        raise DataError(path, "no poses")
    vals = np.asarray(rows)
    if not np.all(np.isfinite(vals)):
        raise DataError(path, "contains NaN or infinite values")
    t_ns = np.asarray(t, dtype=np.int64)
    bad = np.nonzero(np.diff(t_ns) <= 0)[0]
    if bad.size:
        raise DataError(path, f"timestamps not increasing after pose {int(bad[0]) + 1}")
    norms = np.linalg.norm(vals[:, 3:7], axis=1)
    if np.any(norms < 1e-6):
        raise DataError(path, "zero quaternion")
    q_wxyz = np.concatenate([vals[:, 6:7], vals[:, 3:6]], axis=1)
    return Trajectory(t_ns, vals[:, 0:3].copy(), quat_wxyz_to_matrix(q_wxyz))
