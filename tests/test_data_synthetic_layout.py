"""One reader serves real and synthetic ASL layouts and returns exactly what is on disk."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import EUROC_MH01, require

from avio.data import open_sequence
from avio.data.csv_io import read_groundtruth, read_imu_csv
from avio.data.synthetic import generate_sequence
from avio.data.types import Frame


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "seq"
    generate_sequence(out, preset="euroc_like", seconds=1.0, seed=3, width=188, height=120,
                      progress=False)
    return out


def _check_against_disk(root: Path, n: int = 5) -> list[Frame]:
    mav0 = root / "mav0"
    imu = read_imu_csv(mav0 / "imu0" / "data.csv")
    gt = read_groundtruth(mav0 / "state_groundtruth_estimate0" / "data.csv")
    with open_sequence(root) as seq:
        frames = [seq.frame(i) for i in range(n)]
        np.testing.assert_array_equal(seq.imu.t_ns, imu.t_ns)
        np.testing.assert_array_equal(seq.imu.acc, imu.acc)
        np.testing.assert_array_equal(seq.groundtruth.p_wb, gt.p_wb)
        names = sorted((mav0 / "cam0" / "data").iterdir())
        t_files = np.array([int(p.stem) for p in names])
        assert set(seq.frame_times_ns.tolist()) <= set(t_files.tolist())
    # Consecutive frames' IMU tile time exactly: each interval starts where the last ended.
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        assert b.imu.t_ns[0] == a.t_ns and b.imu.t_ns[-1] == b.t_ns
        np.testing.assert_array_equal(b.imu.gyro[0], a.imu.gyro[-1])
    return frames


def test_synthetic_layout_reads_back_exactly(synthetic: Path) -> None:
    frames = _check_against_disk(synthetic)
    for f in frames:
        raw = cv2.imread(str(synthetic / "mav0" / "cam0" / "data" / f"{f.t_ns}.png"),
                         cv2.IMREAD_GRAYSCALE)
        np.testing.assert_array_equal(f.image, raw)  # zero distortion: identity, no resampling
        d = cv2.imread(str(synthetic / "mav0" / "depth0" / "data" / f"{f.t_ns}.png"),
                       cv2.IMREAD_UNCHANGED)
        assert f.depth is not None and f.depth.dtype == np.float32
        np.testing.assert_allclose(f.depth, d.astype(np.float32) / 1000.0, rtol=0, atol=1e-6)


def test_real_and_synthetic_give_the_same_records(synthetic: Path) -> None:
    real = _check_against_disk(require(EUROC_MH01), n=3)
    synth = _check_against_disk(synthetic, n=3)
    for r, s in zip(real, synth, strict=True):
        assert type(r) is type(s)
        assert r.image.dtype == s.image.dtype == np.uint8 and r.image.ndim == s.image.ndim == 2
        assert r.imu.gyro.dtype == s.imu.gyro.dtype == np.float64
        assert r.depth is None and s.depth is not None
