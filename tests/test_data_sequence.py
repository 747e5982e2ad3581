"""ASL folder sequences: frames, IMU tiling, depth, ground truth, and every bad-input error."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.asl import FRAME_DT_NS, T0_NS, make_asl, textured_image

from avio.data import open_sequence
from avio.data.csv_io import read_imu_csv
from avio.errors import (
    CalibrationError,
    ConfigError,
    DataError,
    GroundTruthError,
    ImageError,
    ImuGapError,
    TimestampError,
)


def _cat_imu(frames) -> tuple[np.ndarray, np.ndarray]:
    t = np.concatenate([f.imu.t_ns[1:] if f.index else f.imu.t_ns for f in frames])
    g = np.concatenate([f.imu.gyro[1:] if f.index else f.imu.gyro for f in frames])
    return t, g


# --- the real excerpt -------------------------------------------------------------------------
def test_mh01_excerpt_reads_600_frames_with_tiling_imu(mh01: Path) -> None:
    seq = open_sequence(mh01)
    assert len(seq) == 600 and seq.frame_times_ns.size == 600
    s = seq.summary()
    assert s["camera_hz"] == pytest.approx(20.0, abs=1e-3)
    assert s["imu_hz"] == pytest.approx(200.0, abs=1e-2)
    assert s["resolution"] == [752, 480] and s["camera_model"] == "pinhole-radtan"
    # the real-IMU excerpt's ground truth is the dataset's poses only (8 columns, data README)
    assert s["has_groundtruth"] and s["groundtruth_has_biases"] is False
    assert 4.0 < s["path_length_m"] < 8.0  # README: "moves ... over about 6 m"
    json.dumps(s)  # JSON-ready
    assert seq.imu_noise is not None and seq.imu_noise.gyro_noise_density == pytest.approx(
        1.6968e-4
    )
    np.testing.assert_allclose(
        seq.T_bc[0, :3], [0.0148655429818, -0.999880929698, 0.00414029679422]
    )
    frames = []
    for f in seq:
        frames.append(f)
        if len(frames) == 5:
            break
    assert [f.index for f in frames] == list(range(5))
    assert len(frames[0].imu) == 1 and frames[0].imu.t_ns[0] == frames[0].t_ns
    for a, b in zip(frames, frames[1:], strict=False):
        assert b.imu.t_ns[0] == a.t_ns and b.imu.t_ns[-1] == b.t_ns
        np.testing.assert_array_equal(b.imu.gyro[0], a.imu.gyro[-1])  # shared boundary sample
        assert 10 <= len(b.imu) <= 12  # 50 ms at 200 Hz + the two boundaries
    # the raw IMU samples strictly inside the span are all there, once
    t_cat, g_cat = _cat_imu(frames)
    raw = read_imu_csv(mh01 / "mav0" / "imu0" / "data.csv")
    inner = (raw.t_ns > frames[0].t_ns) & (raw.t_ns < frames[-1].t_ns)
    assert set(raw.t_ns[inner].tolist()) <= set(t_cat.tolist())
    assert np.all(np.diff(t_cat) > 0)
    f3 = seq.frame(3)
    np.testing.assert_array_equal(f3.image, frames[3].image)
    assert f3.image.shape == (480, 752) and f3.image.dtype == np.uint8


def test_mh01_start_stop_and_resize(mh01: Path) -> None:
    seq = open_sequence(mh01, start=100, stop=110, resize=(376, 240))
    full = open_sequence(mh01)
    assert len(seq) == 10
    np.testing.assert_array_equal(seq.frame_times_ns, full.frame_times_ns[100:110])
    f = seq.frame(0)
    assert f.image.shape == (240, 376) and len(f.imu) == 1
    assert seq.camera == full.camera.scaled(376, 240)
    assert seq.frame(-1).t_ns == full.frame(109).t_ns


# --- synthetic ASL folders --------------------------------------------------------------------
def test_zero_distortion_images_are_the_png_pixels(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4)
    seq = open_sequence(root)
    assert seq.raw_camera_model == "pinhole-radtan" and not seq.has_depth
    for k, f in enumerate(seq):
        np.testing.assert_array_equal(f.image, textured_image(64, 48, k))
        assert f.depth is None and f.extras["source_index"] == k
    assert seq.camera == seq.calibration.pinhole


def test_depth_stream_in_metres(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3, depth=True)
    seq = open_sequence(root, resize=(32, 24))
    png = cv2.imread(
        str(root / "mav0" / "depth0" / "data" / f"{T0_NS + FRAME_DT_NS}.png"), cv2.IMREAD_UNCHANGED
    )
    full = open_sequence(root).frame(1).depth
    assert full.dtype == np.float32
    np.testing.assert_array_equal(full, png.astype(np.float32) / 1000.0)
    assert full[0, 0] == 0.0  # invalid stays 0
    small = seq.frame(1).depth
    assert small.shape == (24, 32) and set(np.unique(small)) <= set(np.unique(full))
    assert seq.summary()["has_depth"]


def test_frames_outside_the_imu_span_are_dropped(tmp_path: Path) -> None:
    # IMU starts 20 ms after frame 0 and ends 20 ms before frame 5: frames 1..4 remain
    root = make_asl(tmp_path / "s", n_frames=6, imu_before_s=-0.02, imu_after_s=-0.02)
    seq = open_sequence(root)
    assert len(seq) == 4 and seq.frames_outside_imu == 2
    assert seq.frame_times_ns[0] == T0_NS + FRAME_DT_NS
    first = seq.frame(0)
    assert len(first.imu) == 1 and first.extras["source_index"] == 1


def test_ground_truth_as_tum_file(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4, groundtruth=False)
    assert open_sequence(root).groundtruth is None
    tum = tmp_path / "gt.txt"
    lines = [f"{(T0_NS + k * 10_000_000) / 1e9:.9f} {0.3 * k} 0 0 0 0 0 1" for k in range(0, 20)]
    tum.write_text("\n".join(lines) + "\n")
    seq = open_sequence(root, groundtruth=tum)
    s = seq.summary()
    # frames span 150 ms: poses 0..15 at 10 ms, 0.3 m apart
    assert s["has_groundtruth"] and s["path_length_m"] == pytest.approx(15 * 0.3)


def test_tumvi_layout_with_camchain_and_mocap(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4, groundtruth=False)
    mav0 = root / "mav0"
    (mav0 / "cam0" / "sensor.yaml").unlink()  # TUM-VI: the calibration is dso/camchain.yaml
    (root / "dso").mkdir()
    (root / "dso" / "camchain.yaml").write_text(
        "cam0:\n  T_cam_imu:\n  - [1, 0, 0, 0.1]\n  - [0, 1, 0, 0]\n  - [0, 0, 1, 0]\n"
        "  - [0, 0, 0, 1]\n  camera_model: pinhole\n"
        "  distortion_coeffs: [0.0035, 0.0007, -0.002, 0.0002]\n"
        "  distortion_model: equidistant\n  intrinsics: [20.0, 20.0, 31.5, 23.5]\n"
        "  resolution: [64, 48]\n"
    )
    (mav0 / "mocap0").mkdir()
    t = [T0_NS + k * 10_000_000 for k in range(20)]
    (mav0 / "mocap0" / "data.csv").write_text(
        "#timestamp [ns],px,py,pz,qw,qx,qy,qz\n"
        + "".join(f"{ti},0,{0.01 * k},0,1,0,0,0\n" for k, ti in enumerate(t))
    )
    seq = open_sequence(root)
    assert seq.raw_camera_model == "pinhole-equidistant"
    np.testing.assert_allclose(seq.T_bc[:3, 3], [-0.1, 0, 0])
    assert seq.groundtruth is not None and not seq.groundtruth.has_biases
    f = seq.frame(2)
    assert f.image.shape == (48, 64)


def test_sequence_root_may_be_mav0_itself(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    assert len(open_sequence(root / "mav0")) == 3


# --- bad input: one test per failure, each on a broken copy -----------------------------------
def test_missing_image_file(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4)
    victim = root / "mav0" / "cam0" / "data" / f"{T0_NS + 2 * FRAME_DT_NS}.png"
    victim.unlink()
    with pytest.raises(ImageError, match="not found") as info:
        open_sequence(root)
    assert info.value.path == victim


def test_corrupt_png(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4)
    victim = root / "mav0" / "cam0" / "data" / f"{T0_NS + FRAME_DT_NS}.png"
    good = victim.read_bytes()
    victim.write_bytes(good[:40])  # truncated: found at opening, 1 of 4 is too many to skip
    with pytest.raises(ImageError, match="truncated") as info:
        open_sequence(root)
    assert info.value.path == victim
    victim.write_bytes(good)
    seq = open_sequence(root)
    victim.write_bytes(good[:40])  # broken after opening: the frame read is the error
    seq.frame(0)
    with pytest.raises(ImageError, match="corrupt") as info:
        seq.frame(1)
    assert info.value.path == victim
    with pytest.raises(ImageError):
        list(seq)
    victim.write_bytes(b"")  # empty file
    with pytest.raises(ImageError, match="corrupt"):
        seq.frame(1)


def _image(root: Path, k: int) -> Path:
    return root / "mav0" / "cam0" / "data" / f"{T0_NS + k * FRAME_DT_NS}.png"


def test_isolated_bad_images_are_skipped_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    root = make_asl(tmp_path / "s", n_frames=60)
    _image(root, 10).unlink()  # missing
    _image(root, 20).write_bytes(_image(root, 20).read_bytes()[:-30])  # truncated
    data = bytearray(_image(root, 30).read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte: a checksum mismatch
    _image(root, 30).write_bytes(bytes(data))
    with caplog.at_level("WARNING", logger="avio.data"):
        seq = open_sequence(root)
    assert len(seq) == 57 and seq.summary()["frames_skipped"] == 3
    kept = set(seq.frame_times_ns.tolist())
    assert not kept & {T0_NS + k * FRAME_DT_NS for k in (10, 20, 30)}
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3 and all(m.startswith("warning: ") for m in lines)
    assert "not found" in lines[0] and "truncated" in lines[1] and "checksum" in lines[2]
    f = seq.frame(10)  # the frame after the gap brings the IMU of both intervals
    assert f.imu.t_ns[0] == T0_NS + 9 * FRAME_DT_NS and f.imu.t_ns[-1] == T0_NS + 11 * FRAME_DT_NS
    assert len(open_sequence(root, start=50)) == 7  # skipped frames are not counted by start


def test_too_many_bad_images_in_a_row_are_an_error(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=100)
    for k in range(40, 44):
        _image(root, k).unlink()
    with pytest.raises(ImageError, match="4 in a row") as info:
        open_sequence(root)
    assert info.value.path == _image(root, 40)


def test_calibration_resolution_mismatch(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=40)
    cv2.imwrite(str(_image(root, 5)), np.zeros((10, 10), np.uint8))  # one odd image: skipped
    assert len(open_sequence(root)) == 39
    p = root / "mav0" / "cam0" / "sensor.yaml"
    p.write_text(p.read_text().replace("resolution: [64, 48]", "resolution: [640, 480]"))
    with pytest.raises(CalibrationError, match="640x480 does not match .* 64x48") as info:
        open_sequence(root)
    assert info.value.path == p


def test_repeated_frame_timestamp_is_dropped(tmp_path: Path,
                                             caplog: pytest.LogCaptureFixture) -> None:
    root = make_asl(tmp_path / "s", n_frames=6)
    csv = root / "mav0" / "cam0" / "data.csv"
    lines = csv.read_text().splitlines()
    lines[3] = lines[2].split(",")[0] + "," + lines[3].split(",")[1]  # entry 3 repeats entry 2
    csv.write_text("\n".join(lines) + "\n")
    with caplog.at_level("WARNING", logger="avio.data"):
        seq = open_sequence(root)
    assert len(seq) == 5 and np.all(np.diff(seq.frame_times_ns) > 0)
    assert "repeating the previous timestamp" in caplog.text and str(csv) in caplog.text


def test_image_path_is_a_folder(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    victim = root / "mav0" / "cam0" / "data" / f"{T0_NS}.png"
    victim.unlink()
    victim.mkdir()
    with pytest.raises(ImageError) as info:
        open_sequence(root)
    assert info.value.path == victim


def test_unreadable_image_wrong_size(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    victim = root / "mav0" / "cam0" / "data" / f"{T0_NS}.png"
    cv2.imwrite(str(victim), np.zeros((10, 10), np.uint8))
    with pytest.raises(ImageError, match="10x10"):
        open_sequence(root).frame(0)


def test_timestamps_not_increasing(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4)
    csv = root / "mav0" / "cam0" / "data.csv"
    lines = csv.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(TimestampError, match="not increasing") as info:
        open_sequence(root)
    assert info.value.path == csv


def test_imu_timestamps_not_increasing(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    csv = root / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(TimestampError, match="not increasing") as info:
        open_sequence(root)
    assert info.value.path == csv


def test_imu_repeats_nan_and_spikes_are_dropped(tmp_path: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    root = make_asl(tmp_path / "s", n_frames=6)
    csv = root / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    clean = read_imu_csv(csv)
    lines[10] = lines[9]  # a repeated sample
    lines[20] = lines[20].split(",")[0] + ",nan,0,0,0,0,9.81"
    t30 = lines[30].split(",")[0]
    lines[30] = f"{t30},17.4,0,0,0,0,9.81"  # a gyro spike at full scale
    lines[40] = lines[40].split(",")[0] + ",0,0,0,176,0,9.81"  # an accelerometer spike
    csv.write_text("\n".join(lines) + "\n")
    with caplog.at_level("WARNING", logger="avio.data"):
        imu = read_imu_csv(csv)
    assert len(imu) == len(clean) - 4 and np.all(np.diff(imu.t_ns) > 0)
    assert np.all(np.isfinite(imu.gyro)) and np.abs(imu.gyro).max() < 1.0
    assert int(t30) not in set(imu.t_ns.tolist())
    text = caplog.text
    assert "repeating the previous timestamp" in text and "NaN" in text and "2 IMU spike" in text
    assert len(open_sequence(root)) == 6
    np.testing.assert_array_equal(read_imu_csv(root / "mav0" / "imu0" / "data.csv").t_ns,
                                  imu.t_ns)  # reading is deterministic


def test_clean_real_imu_has_no_spike(mh01: Path) -> None:
    raw = np.loadtxt(mh01 / "mav0" / "imu0" / "data.csv", delimiter=",", comments="#")
    assert len(read_imu_csv(mh01 / "mav0" / "imu0" / "data.csv")) == raw.shape[0]


def _drop_imu(root: Path, t_from: int, t_to: int) -> Path:
    csv = root / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    keep = [ln for ln in lines if ln.startswith("#") or not t_from <= int(ln.split(",")[0]) <= t_to]
    csv.write_text("\n".join(keep) + "\n")
    return csv


def test_imu_gap_longer_than_bound(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=6)
    # remove the samples from 60 to 130 ms inside the frames' span: 55 -> 135 ms, an 80 ms gap
    csv = _drop_imu(root, T0_NS + 60_000_000, T0_NS + 130_000_000)
    with pytest.raises(ImuGapError, match="0.0800 s") as info:
        open_sequence(root, max_imu_gap_s=0.05)
    assert info.value.path == csv
    assert len(open_sequence(root, max_imu_gap_s=0.1)) == 6  # a looser bound accepts it


def test_short_imu_gap_is_bridged_long_one_is_an_error(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    root = make_asl(tmp_path / "s", n_frames=20)
    csv = _drop_imu(root, T0_NS + 200_000_000, T0_NS + 300_000_000)  # 0.11 s without samples
    with caplog.at_level("WARNING", logger="avio.data"):
        seq = open_sequence(root)
    assert "bridged 1 IMU gaps (longest 0.110 s" in caplog.text and str(csv) in caplog.text
    assert np.diff(seq.imu.t_ns).max() == 5_000_000  # filled at the log's own rate
    f = seq.frame(5)  # the frame at 250 ms lies in the gap
    assert 10 <= len(f.imu) <= 12 and np.all(np.isfinite(f.imu.acc))
    _drop_imu(root, T0_NS + 300_000_000, T0_NS + 600_000_000)
    with pytest.raises(ImuGapError, match="exceeds max_imu_gap_s=0.25") as info:
        open_sequence(root)
    assert info.value.path == csv


def test_imu_gap_outside_the_frames_span_is_ignored(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4, imu_before_s=0.5)
    _drop_imu(root, T0_NS - 400_000_000, T0_NS - 200_000_000)
    assert len(open_sequence(root)) == 4


def test_no_imu_over_a_frame_interval(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=6)
    _drop_imu(root, T0_NS + 2 * FRAME_DT_NS - 10_000_000, T0_NS + 3 * FRAME_DT_NS + 10_000_000)
    with pytest.raises(ImuGapError, match="no IMU sample between frames 2 and 3"):
        open_sequence(root, max_imu_gap_s=None)


def test_no_frame_within_imu(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    _drop_imu(root, 0, T0_NS + 10 * FRAME_DT_NS)
    csv = root / "mav0" / "imu0" / "data.csv"
    csv.write_text(csv.read_text() + f"{T0_NS + 20 * FRAME_DT_NS},0,0,0,0,0,9.81\n")
    with pytest.raises(DataError):
        open_sequence(root)


def test_missing_calibration(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    (root / "mav0" / "cam0" / "sensor.yaml").unlink()
    with pytest.raises(CalibrationError, match="not found"):
        open_sequence(root)


def test_malformed_calibration(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    p = root / "mav0" / "cam0" / "sensor.yaml"
    p.write_text(p.read_text().replace("distortion_coefficients: [0.0, 0.0, 0.0, 0.0]",
                                       "distortion_coefficients: [0.0, 0.0]"))  # fmt: skip
    with pytest.raises(CalibrationError, match="distortion coefficients needs 4") as info:
        open_sequence(root)
    assert info.value.path == p


def test_malformed_imu_noise_is_an_error_not_ignored(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    (root / "mav0" / "imu0" / "sensor.yaml").write_text("rate_hz: 200\n")
    with pytest.raises(CalibrationError, match="missing keys"):
        open_sequence(root)


def test_malformed_groundtruth(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    gt = root / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    gt.write_text(gt.read_text() + "123,1,2\n")
    with pytest.raises(GroundTruthError):
        open_sequence(root)


def test_depth_problems(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3, depth=True)
    yaml_path = root / "mav0" / "depth0" / "sensor.yaml"
    yaml_path.write_text("sensor_type: depth\n")
    with pytest.raises(CalibrationError, match="depth_scale"):
        open_sequence(root)
    yaml_path.write_text("depth_scale: 1000.0\n")
    victim = root / "mav0" / "depth0" / "data" / f"{T0_NS + FRAME_DT_NS}.png"
    cv2.imwrite(str(victim), np.zeros((48, 64), np.uint8))  # 8-bit: not a depth map
    with pytest.raises(ImageError, match="16-bit"):
        open_sequence(root).frame(1)
    csv = root / "mav0" / "depth0" / "data.csv"
    csv.write_text("\n".join(csv.read_text().splitlines()[:-1]) + "\n")  # last depth missing
    with pytest.raises(TimestampError, match="no depth map") as info:
        open_sequence(root)
    assert info.value.path == csv


def test_bad_arguments(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    with pytest.raises(ConfigError):
        open_sequence(root, start=5)
    with pytest.raises(ConfigError):
        open_sequence(root, max_imu_gap_s=-1.0)
    with pytest.raises(DataError, match="not an ASL"):
        open_sequence(tmp_path)
    with pytest.raises(DataError, match="no such"):
        open_sequence(tmp_path / "absent")
    seq = open_sequence(root)
    with pytest.raises(IndexError):
        seq.frame(3)
