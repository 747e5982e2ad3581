"""The streaming API (avio.vio.stream): the same trajectory as the offline runner however the
measurements arrive, queuing of images the IMU does not cover yet, and bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO

from avio.data.sequence import AslFolderSource, find_calibration, open_sequence
from avio.errors import DataError, ImageError, TimestampError
from avio.eval.trajectory import read_tum
from avio.vio import StreamingVio, StreamResult
from avio.vio.run import make_frontend, run_visual_inertial


def _stream(root: Path) -> StreamingVio:
    return StreamingVio.from_calibration(find_calibration(root), frontend="klt")


@pytest.mark.slow  # two 120-frame runs as subprocesses (~30 s)
def test_example_stream_equals_offline_run_on_mh01(mh01: Path, tmp_path: Path) -> None:
    common = ["--data", str(mh01), "--max-frames", "120", "--threads", "1"]
    offline = subprocess.run(
        [sys.executable, "scripts/run_sequence.py", *common, "--no-plot", "--no-progress",
         "--out", str(tmp_path / "offline")], cwd=REPO, capture_output=True, text=True,
        timeout=300)
    assert offline.returncode == 0, offline.stderr
    live = subprocess.run(
        [sys.executable, "examples/stream_asl.py", *common, "--delay", "4", "--burst", "3",
         "--out", str(tmp_path / "stream.txt")], cwd=REPO, capture_output=True, text=True,
        timeout=300)
    assert live.returncode == 0, live.stderr
    assert "tracking p_wb" in live.stdout and "0 images left waiting" in live.stdout
    a, b = read_tum(tmp_path / "offline" / "trajectory.txt"), read_tum(tmp_path / "stream.txt")
    assert len(a) == len(b) == 120
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    assert np.abs(a.p_wb - b.p_wb).max() < 1e-6


def test_stream_with_late_images_and_imu_bursts_equals_offline(room_4s: Path) -> None:
    n_frames = 50  # 2.5 s: the static start at 1 s, then tracking
    with open_sequence(room_4s) as seq:
        offline = run_visual_inertial(seq, make_frontend("klt"), max_frames=n_frames,
                                      progress=False)
    source = AslFolderSource(room_4s)
    imu, t_img = source.imu, source.times_ns[:n_frames]
    seen: list[StreamResult] = []
    vio = _stream(room_4s)
    vio.on_result = seen.append
    returned: list[StreamResult] = []
    j, burst = 0, 23  # 115 ms of IMU per message: two or three images wait for each
    for k in range(0, len(imu), burst):
        arrival = imu.t_ns[min(k + burst, len(imu)) - 1]  # a burst arrives with its last sample
        while j < len(t_img) and t_img[j] < arrival:  # images arrive at their own time
            result = vio.add_image(int(t_img[j]), source.read_image(j))
            returned += [] if result is None else [result]
            j += 1
        returned += vio.add_imu_batch(imu.t_ns[k:k + burst], imu.gyro[k:k + burst],
                                      imu.acc[k:k + burst])
    assert [r.frame_id for r in returned] == list(range(n_frames))
    assert seen == returned and vio.queued == 0 and vio.dropped == 0
    assert vio.init == offline["init"]
    t_ns, p, R = vio.trajectory()
    np.testing.assert_array_equal(t_ns, offline["t_ns"])
    assert np.abs(p - offline["p_wb"]).max() < 1e-9 and np.abs(R - offline["R_wb"]).max() < 1e-9
    before = [r for r in returned if not r.initialised]
    assert before and all(r.status == "not initialised yet" and r.p_wb is None for r in before)
    last = returned[-1]
    assert last.status == "tracking" and last.ba is not None and last.bg is not None
    np.testing.assert_allclose(last.T_wb[:3, 3], p[-1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(last.q_wxyz), 1.0)


def test_image_before_any_imu_waits_and_older_than_imu_is_dropped(room_4s: Path) -> None:
    source = AslFolderSource(room_4s)
    imu, t_img = source.imu, source.times_ns
    vio = _stream(room_4s)
    shift = vio.imu_shift_ns  # the centered hold's half period: the IMU times the stream keeps
    early = int(imu.t_ns[0]) + shift - 1  # older than every IMU sample: never propagated to
    assert vio.add_image(early, source.read_image(0)) is None
    assert vio.add_image(int(t_img[1]), source.read_image(1)) is None and vio.queued == 2
    upto = int(np.searchsorted(imu.t_ns + shift, t_img[1])) + 1
    released = vio.add_imu_batch(imu.t_ns[:upto], imu.gyro[:upto], imu.acc[:upto])
    assert [(r.frame_id, r.t_ns, r.status) for r in released] == [
        (0, int(t_img[1]), "not initialised yet")]
    assert vio.queued == 0 and vio.dropped == 1
    assert vio.add_imu(int(imu.t_ns[upto]), imu.gyro[upto], imu.acc[upto]) == []


def test_broken_image_reader_skips_the_frame_and_hands_its_imu_on(room_4s: Path) -> None:
    source = AslFolderSource(room_4s)
    vio = _stream(room_4s)
    vio.add_imu_batch(source.imu.t_ns, source.imu.gyro, source.imu.acc)

    def broken() -> np.ndarray:
        raise ImageError("frame.png", "truncated")

    with pytest.raises(ImageError):  # the first frame is never skipped
        vio.add_image(int(source.times_ns[0]), broken)
    results = [vio.add_image(int(source.times_ns[i]), lambda i=i: source.read_image(i))
               if i != 2 else vio.add_image(int(source.times_ns[i]), broken)
               for i in range(1, 5)]
    assert [(r.frame_id, r.status) for r in results] == [
        (0, "not initialised yet"), (1, "image skipped"), (2, "not initialised yet"),
        (3, "not initialised yet")]
    assert len(vio.trajectory()[0]) == 3


def test_bad_input_raises_clear_errors(room_4s: Path) -> None:
    source = AslFolderSource(room_4s)
    imu = source.imu
    vio = _stream(room_4s)
    vio.add_imu_batch(imu.t_ns[:10], imu.gyro[:10], imu.acc[:10])
    with pytest.raises(TimestampError, match="not after the previous"):
        vio.add_imu(int(imu.t_ns[9]), imu.gyro[9], imu.acc[9])
    with pytest.raises(TimestampError, match="not after the previous"):  # within a batch
        vio.add_imu_batch(imu.t_ns[[11, 10]], imu.gyro[10:12], imu.acc[10:12])
    with pytest.raises(DataError, match="non-finite"):
        vio.add_imu(int(imu.t_ns[10]), [np.nan, 0, 0], imu.acc[10])
    vio.add_imu(int(imu.t_ns[10]), imu.gyro[10], imu.acc[10])  # nothing of the bad calls kept
    raw = source.read_image(0)
    with pytest.raises(ImageError, match="calibration"):
        vio.add_image(int(source.times_ns[0]), raw[:, :-8])
    vio.add_image(int(source.times_ns[0]), raw)
    with pytest.raises(TimestampError, match="image time"):
        vio.add_image(int(source.times_ns[0]), raw)
