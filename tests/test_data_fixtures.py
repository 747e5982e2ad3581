"""The ASL builders of ``helpers.asl`` write what they say."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from helpers.asl import FRAME_DT_NS, IMU_DT_NS, T0_NS, make_asl

from avio.data.csv_io import read_imu_csv


def test_make_asl_writes_a_200hz_imu_around_the_frames(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "seq", n_frames=4, imu_before_s=0.1, imu_after_s=0.02)
    imu = read_imu_csv(root / "mav0" / "imu0" / "data.csv")
    assert imu.t_ns[0] == T0_NS - 100_000_000
    assert imu.t_ns[-1] == T0_NS + 3 * FRAME_DT_NS + 20_000_000
    assert np.all(np.diff(imu.t_ns) == IMU_DT_NS)
    assert len(list((root / "mav0" / "cam0" / "data").glob("*.png"))) == 4
