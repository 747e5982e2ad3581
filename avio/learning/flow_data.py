"""Clips of frames with ground-truth depth and poses, read from synthetic ASL sequences.

A sequence folder holds ``mav0/cam0`` (images, ``sensor.yaml`` with pinhole intrinsics and
T_BS), ``mav0/depth0/data/<ts>.png`` (16-bit z-depth in mm, 0 = invalid) and
``mav0/state_groundtruth_estimate0/data.csv``; body poses are interpolated at the frame times
(linear position, slerp rotation). A clip is ``clip_len`` frames ``stride`` apart, optionally
shrunk by a random factor, cropped and photometrically augmented (the same for all frames of a
clip).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from avio.data.csv_io import read_groundtruth, read_yaml
from avio.data.pose_interp import interpolate_poses
from avio.errors import CalibrationError, ConfigError, DataError, ImageError


@dataclass
class FlowSequence:
    """One sequence's frame list, calibration and ground-truth body poses at the frame times."""

    root: Path
    t_ns: np.ndarray
    image_paths: list[Path]
    depth_paths: list[Path]
    R_wb: np.ndarray  # (N,3,3)
    t_wb: np.ndarray  # (N,3)
    T_bc: np.ndarray  # (4,4)
    intrinsics: np.ndarray  # (4,) fx fy cx cy
    width: int
    height: int

    def __len__(self) -> int:
        return len(self.t_ns)


def _read_frame_list(csv_path: Path) -> tuple[np.ndarray, list[str]]:
    if not csv_path.is_file():
        raise DataError(csv_path, "frame list missing")
    ts, names = [], []
    with open(csv_path, newline="") as fh:
        for row in csv.reader(fh):
            if not row or row[0].lstrip().startswith("#"):
                continue
            if len(row) < 2:
                raise DataError(csv_path, f"expected 'timestamp,filename' rows, got {row}")
            ts.append(int(row[0]))
            names.append(row[1].strip())
    if not ts:
        raise DataError(csv_path, "no frames listed")
    return np.asarray(ts, dtype=np.int64), names


def read_camera(sensor_yaml: Path) -> tuple[np.ndarray, np.ndarray, int, int]:
    """EuRoC cam ``sensor.yaml`` -> intrinsics (4,), T_bc (4,4), width, height (pinhole only)."""
    y = read_yaml(sensor_yaml)
    try:
        K = np.asarray(y["intrinsics"], dtype=np.float64)
        T = np.asarray(y["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
        w, h = (int(v) for v in y["resolution"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(sensor_yaml, f"missing or malformed key: {exc}") from exc
    dist = np.asarray(y.get("distortion_coefficients", [0.0]), dtype=np.float64)
    if K.shape != (4,):
        raise CalibrationError(sensor_yaml, f"intrinsics must have 4 values, got {K.tolist()}")
    if np.any(dist != 0):
        raise CalibrationError(sensor_yaml, "flow clips need undistorted (zero distortion) images")
    return K, T, w, h


def read_flow_sequence(root: str | Path) -> FlowSequence:
    """Read a synthetic ASL sequence folder (``root/mav0/...``) for flow supervision."""
    root = Path(root)
    mav0 = root / "mav0"
    if not mav0.is_dir():
        raise DataError(root, "not an ASL sequence (no mav0/ folder)")
    t_ns, names = _read_frame_list(mav0 / "cam0" / "data.csv")
    K, T_bc, w, h = read_camera(mav0 / "cam0" / "sensor.yaml")
    depth_dir = mav0 / "depth0" / "data"
    if not depth_dir.is_dir():
        raise DataError(depth_dir, "ground-truth depth folder missing (synthetic data needed)")
    images = [mav0 / "cam0" / "data" / n for n in names]
    depths = [depth_dir / n for n in names]
    gt = read_groundtruth(mav0 / "state_groundtruth_estimate0" / "data.csv")
    R, p = interpolate_poses(gt.t_ns, gt.R_wb, gt.p_wb, t_ns, root)
    return FlowSequence(root, t_ns, images, depths, R, p, T_bc, K, w, h)


def load_gray(path: Path) -> np.ndarray:
    """8-bit grey image, or ImageError."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ImageError(path, "missing or unreadable image")
    return img


def load_depth(path: Path, scale: float = 1000.0) -> np.ndarray:
    """16-bit depth PNG (mm) -> float32 metres, 0 where invalid."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.dtype != np.uint16:
        raise ImageError(path, "missing, unreadable or not a 16-bit depth PNG")
    return d.astype(np.float32) / scale


def photometric_augment(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random gain, bias, gamma, per-frame brightness jitter and sensor noise (uint8 in/out)."""
    x = images.astype(np.float32) / 255.0
    gamma = rng.uniform(0.7, 1.4)
    x = np.power(np.clip(x, 0.0, 1.0), gamma)
    gain = rng.uniform(0.6, 1.4) * rng.uniform(0.92, 1.08, size=(len(x), 1, 1))
    bias = rng.uniform(-0.08, 0.08)
    x = x * gain + bias
    x = x + rng.normal(0.0, rng.uniform(0.0, 0.02), size=x.shape)
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def shrink_clip(images: np.ndarray, depth: np.ndarray, K: np.ndarray, size: tuple[int, int]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resize a clip to ``size`` (w, h): images INTER_AREA (as the learned front end shrinks
    frames), depth nearest (never blended across edges), intrinsics pixel-centre aligned."""
    h, w = images.shape[1:]
    nw, nh = size
    sx, sy = nw / w, nh / h
    images = np.stack([cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in images])
    depth = np.stack([cv2.resize(d, size, interpolation=cv2.INTER_NEAREST) for d in depth])
    K = np.array([K[0] * sx, K[1] * sy, (K[2] + 0.5) * sx - 0.5, (K[3] + 0.5) * sy - 0.5])
    return images, depth, K


@dataclass
class Clip:
    """Frames of one clip as tensors: images uint8 (F,H,W), depth m (F,H,W), body poses."""

    images: torch.Tensor
    depth: torch.Tensor
    R_wb: torch.Tensor
    t_wb: torch.Tensor
    T_bc: torch.Tensor
    intrinsics: torch.Tensor


class ClipDataset(torch.utils.data.Dataset):
    """Deterministic random clips: item ``i`` always yields the same sequence, frames, crop, aug.

    ``size`` items; each picks a sequence, a stride in [1, max_stride] and a start frame from
    a generator seeded by (seed, i). ``scale = (p, s_min)`` shrinks a clip with probability p
    by a factor drawn in [s_min, 1] (never below the crop), so that full-resolution sequences
    also teach the network the frames it sees after the front end's own shrinking.
    """

    def __init__(self, sequences: list[FlowSequence], clip_len: int, size: int, seed: int = 0,
                 max_stride: int = 2, crop: tuple[int, int] | None = None,
                 augment: bool = True, scale: tuple[float, float] | None = None) -> None:
        if not sequences:
            raise ConfigError("no sequences")
        too_short = [s.root for s in sequences if len(s) < clip_len]
        if too_short:
            raise DataError(too_short[0], f"fewer than {clip_len} frames")
        self.sequences, self.clip_len, self.size = sequences, clip_len, size
        self.seed, self.max_stride, self.crop, self.augment = seed, max_stride, crop, augment
        if scale is not None and not (0.0 <= scale[0] <= 1.0 and 0.0 < scale[1] <= 1.0):
            raise ConfigError(
                f"scale must be (probability in [0, 1], s_min in (0, 1]), got {scale}")
        self.scale = scale

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> Clip:
        rng = np.random.default_rng([self.seed, int(i)])
        seq = self.sequences[int(rng.integers(len(self.sequences)))]
        stride = int(rng.integers(1, self.max_stride + 1))
        stride = min(stride, (len(seq) - 1) // max(self.clip_len - 1, 1))
        stride = max(stride, 1)
        start = int(rng.integers(0, len(seq) - (self.clip_len - 1) * stride))
        idx = start + stride * np.arange(self.clip_len)
        if rng.random() < 0.5:  # play backwards too
            idx = idx[::-1].copy()
        images = np.stack([load_gray(seq.image_paths[k]) for k in idx])
        depth = np.stack([load_depth(seq.depth_paths[k]) for k in idx])
        K = seq.intrinsics.copy()
        if self.scale is not None and rng.random() < self.scale[0]:
            h, w = images.shape[1:]
            cw, ch = self.crop if self.crop is not None else (1, 1)
            lo = max(self.scale[1], cw / w, ch / h)
            f = float(rng.uniform(lo, 1.0)) if lo < 1.0 else 1.0
            if f < 1.0:
                size = (max(cw, round(w * f)), max(ch, round(h * f)))
                images, depth, K = shrink_clip(images, depth, K, size)
        if self.crop is not None:
            cw, ch = self.crop
            h, w = images.shape[1:]
            if cw > w or ch > h:
                raise ConfigError(f"crop {self.crop} larger than the images {w}x{h}")
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            images, depth = images[:, y0:y0 + ch, x0:x0 + cw], depth[:, y0:y0 + ch, x0:x0 + cw]
            K[2] -= x0
            K[3] -= y0
        if self.augment:
            images = photometric_augment(images, rng)
        return Clip(torch.from_numpy(np.ascontiguousarray(images)),
                    torch.from_numpy(np.ascontiguousarray(depth)),
                    torch.from_numpy(seq.R_wb[idx]).float(),
                    torch.from_numpy(seq.t_wb[idx]).float(),
                    torch.from_numpy(seq.T_bc).float(), torch.from_numpy(K).float())


def find_sequences(root: str | Path) -> list[FlowSequence]:
    """Every sequence folder (holding ``mav0/``) directly under ``root``, or ``root`` itself.

    Hidden folders (a generator's temporary output) are skipped.
    """
    root = Path(root)
    if (root / "mav0").is_dir():
        return [read_flow_sequence(root)]
    found = root.iterdir() if root.is_dir() else iter(())
    dirs = sorted(p for p in found if (p / "mav0").is_dir() and not p.name.startswith("."))
    if not dirs:
        raise DataError(root, "no ASL sequences (folders with mav0/) found")
    return [read_flow_sequence(d) for d in dirs]
