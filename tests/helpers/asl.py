"""Builders of small ASL folders for the data tests (checked in ``test_data_fixtures.py``).

``make_asl`` writes a synthetic EuRoC-layout sequence in a temporary folder: textured PNGs,
a ``sensor.yaml`` with chosen distortion, a 200 Hz IMU log, ground truth and, optionally, a
``depth0`` stream; ``copy_euroc_excerpt`` copies the first frames of a real sequence.
``assert_same_sequences`` checks that two sequences (a folder and a bag of it) read the same.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

T0_NS = 1_403_636_584_763_555_584
FRAME_DT_NS = 50_000_000
IMU_DT_NS = 5_000_000
T_BS = [
    0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
    0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
    -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
    0.0, 0.0, 0.0, 1.0,
]  # fmt: skip


def sensor_yaml(
    width: int,
    height: int,
    intrinsics: list[float],
    distortion: list[float],
    model: str = "radial-tangential",
) -> str:
    """Text of a EuRoC-style cam0 ``sensor.yaml``."""
    return (
        "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n"
        f"  data: {T_BS}\nrate_hz: 20\nresolution: [{width}, {height}]\n"
        f"camera_model: pinhole\nintrinsics: {intrinsics}\n"
        f"distortion_model: {model}\ndistortion_coefficients: {distortion}\n"
    )


IMU_YAML = (
    "sensor_type: imu\nrate_hz: 200\ngyroscope_noise_density: 1.6968e-04\n"
    "gyroscope_random_walk: 1.9393e-05\naccelerometer_noise_density: 2.0e-3\n"
    "accelerometer_random_walk: 3.0e-3\n"
)


def textured_image(width: int, height: int, seed: int) -> np.ndarray:
    """A smooth random texture (uint8), different per seed."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(max(height // 8, 2), max(width // 8, 2)), dtype=np.uint8)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)


def write_csv(path: Path, header: str, rows: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#" + header + "\n" + "".join(r + "\n" for r in rows))


def make_asl(
    root: Path,
    n_frames: int = 6,
    width: int = 64,
    height: int = 48,
    distortion: list[float] | None = None,
    imu_before_s: float = 0.1,
    imu_after_s: float = 0.1,
    depth: bool = False,
    groundtruth: bool = True,
) -> Path:
    """Write a small ASL sequence under ``root`` (returns ``root``); IMU at 200 Hz."""
    mav0 = root / "mav0"
    dist = [0.0, 0.0, 0.0, 0.0] if distortion is None else distortion
    intr = [0.8 * width, 0.8 * width, width / 2 - 0.5, height / 2 - 0.5]
    (mav0 / "cam0" / "data").mkdir(parents=True)
    (mav0 / "cam0" / "sensor.yaml").write_text(sensor_yaml(width, height, intr, dist))
    times = [T0_NS + k * FRAME_DT_NS for k in range(n_frames)]
    for k, t in enumerate(times):
        cv2.imwrite(str(mav0 / "cam0" / "data" / f"{t}.png"), textured_image(width, height, k))
    write_csv(
        mav0 / "cam0" / "data.csv", "timestamp [ns],filename", [f"{t},{t}.png" for t in times]
    )
    t_imu = np.arange(
        times[0] - int(imu_before_s * 1e9), times[-1] + int(imu_after_s * 1e9) + 1, IMU_DT_NS
    )
    rng = np.random.default_rng(7)
    vals = rng.normal(size=(t_imu.size, 6)) * [0.1, 0.1, 0.1, 0.5, 0.5, 0.5] + [0, 0, 0, 0, 0, 9.81]
    write_csv(
        mav0 / "imu0" / "data.csv",
        "timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z",
        [f"{t}," + ",".join(f"{v:.9f}" for v in row) for t, row in zip(t_imu, vals, strict=True)],
    )
    (mav0 / "imu0" / "sensor.yaml").write_text(IMU_YAML)
    if groundtruth:
        t_gt = np.arange(times[0] - 50_000_000, times[-1] + 50_000_001, IMU_DT_NS)
        rows = [f"{t},{0.1 * i:.6f},0.0,1.0,1.0,0.0,0.0,0.0" for i, t in enumerate(t_gt)]
        write_csv(mav0 / "state_groundtruth_estimate0" / "data.csv", "timestamp,p,q", rows)
    if depth:
        (mav0 / "depth0" / "data").mkdir(parents=True)
        (mav0 / "depth0" / "sensor.yaml").write_text("sensor_type: depth\ndepth_scale: 1000.0\n")
        for k, t in enumerate(times):
            d = 500 + 40 * textured_image(width, height, 100 + k).astype(np.uint16)
            d[:2, :3] = 0  # a few invalid pixels
            cv2.imwrite(str(mav0 / "depth0" / "data" / f"{t}.png"), d)
        write_csv(
            mav0 / "depth0" / "data.csv", "timestamp [ns],filename", [f"{t},{t}.png" for t in times]
        )
    return root


def copy_euroc_excerpt(src: Path, dst: Path, n_frames: int, margin_s: float = 0.05) -> Path:
    """The first ``n_frames`` of a real EuRoC folder with the IMU and ground truth around them."""
    s0, d0 = src / "mav0", dst / "mav0"
    lines = [
        ln for ln in (s0 / "cam0" / "data.csv").read_text().splitlines() if ln and ln[0] != "#"
    ]
    lines = lines[:n_frames]
    (d0 / "cam0" / "data").mkdir(parents=True)
    for ln in lines:
        name = ln.split(",")[1].strip()
        shutil.copy(s0 / "cam0" / "data" / name, d0 / "cam0" / "data" / name)
    write_csv(d0 / "cam0" / "data.csv", "timestamp [ns],filename", lines)
    shutil.copy(s0 / "cam0" / "sensor.yaml", d0 / "cam0" / "sensor.yaml")
    t_first, t_last = int(lines[0].split(",")[0]), int(lines[-1].split(",")[0])
    lo, hi = t_first - int(margin_s * 1e9), t_last + int(margin_s * 1e9)
    for sub in ("imu0", "state_groundtruth_estimate0"):
        src_lines = (s0 / sub / "data.csv").read_text().splitlines()
        keep = [ln for ln in src_lines[1:] if ln and lo <= int(ln.split(",")[0]) <= hi]
        (d0 / sub).mkdir(parents=True)
        (d0 / sub / "data.csv").write_text("\n".join([src_lines[0], *keep]) + "\n")
        if (s0 / sub / "sensor.yaml").is_file():
            shutil.copy(s0 / sub / "sensor.yaml", d0 / sub / "sensor.yaml")
    return dst


def assert_same_sequences(a, b) -> None:  # noqa: ANN001 - two avio.data.Sequence
    """The two sequences give the same frames: times, images, IMU, camera (bags vs folders)."""
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.frame_times_ns, b.frame_times_ns)
    np.testing.assert_array_equal(a.T_bc, b.T_bc)
    assert a.camera == b.camera and a.imu_noise == b.imu_noise
    for fa, fb in zip(a, b, strict=True):
        assert fa.index == fb.index and fa.t_ns == fb.t_ns
        np.testing.assert_array_equal(fa.image, fb.image)
        np.testing.assert_array_equal(fa.imu.t_ns, fb.imu.t_ns)
        np.testing.assert_array_equal(fa.imu.gyro, fb.imu.gyro)
        np.testing.assert_array_equal(fa.imu.acc, fb.imu.acc)
    assert a.summary()["frames"] == b.summary()["frames"]
