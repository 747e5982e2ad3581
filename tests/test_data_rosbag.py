"""ROS1 bags: a bag written here with rosbags' writer reads back identical to the ASL folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.asl import assert_same_sequences, copy_euroc_excerpt, make_asl
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

from avio.data import open_sequence
from avio.data.csv_io import read_imu_csv
from avio.data.rosbag import _image_array
from avio.errors import CalibrationError, DataError, TimestampError

TS = get_typestore(Stores.ROS1_NOETIC)
T = TS.types
IMAGE, IMU = "sensor_msgs/msg/Image", "sensor_msgs/msg/Imu"


def _header(t_ns: int, frame: str) -> object:
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)


def image_msg(t_ns: int, img: np.ndarray, encoding: str = "mono8") -> object:
    h, w = img.shape[:2]
    data = np.ascontiguousarray(img).view(np.uint8).reshape(-1)
    return T[IMAGE](
        header=_header(t_ns, "cam0"), height=h, width=w, encoding=encoding,
        is_bigendian=0, step=data.size // h, data=data,
    )  # fmt: skip


def imu_msg(t_ns: int, gyro: np.ndarray, acc: np.ndarray) -> object:
    v3 = T["geometry_msgs/msg/Vector3"]
    return T[IMU](
        header=_header(t_ns, "imu4"),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9), angular_velocity=v3(*map(float, gyro)),
        angular_velocity_covariance=np.zeros(9), linear_acceleration=v3(*map(float, acc)),
        linear_acceleration_covariance=np.zeros(9),
    )  # fmt: skip


def write_bag_from_folder(
    root: Path, bag: Path, record_delay_ns: int = 1_000_000, swap_stamps: bool = False
) -> Path:
    """The folder's cam0 and imu0 as a ROS1 bag; record time = header stamp + a delay."""
    mav0 = root / "mav0"
    rows = [ln.split(",") for ln in (mav0 / "cam0" / "data.csv").read_text().splitlines()
            if ln and not ln.startswith("#")]  # fmt: skip
    imu = read_imu_csv(mav0 / "imu0" / "data.csv")
    stamps = [int(r[0]) for r in rows]
    if swap_stamps:
        stamps[1], stamps[2] = stamps[2], stamps[1]
    msgs = []
    for (t_rec, name), t in zip(rows, stamps, strict=True):  # recorded in the folder's order
        img = cv2.imread(str(mav0 / "cam0" / "data" / name.strip()), cv2.IMREAD_UNCHANGED)
        msgs.append((int(t_rec) + record_delay_ns, "img", image_msg(t, img)))
    for t, g, a in zip(imu.t_ns.tolist(), imu.gyro, imu.acc, strict=True):
        msgs.append((t + record_delay_ns, "imu", imu_msg(t, g, a)))
    msgs.sort(key=lambda m: (m[0], m[1]))
    with Writer(bag) as w:
        conns = {
            "img": w.add_connection("/cam0/image_raw", IMAGE, typestore=TS),
            "imu": w.add_connection("/imu0", IMU, typestore=TS),
        }
        for t, kind, msg in msgs:
            w.write(conns[kind], t, TS.serialize_ros1(msg, IMAGE if kind == "img" else IMU))
    return bag


def test_real_excerpt_bag_reads_identical_to_folder(mh01: Path, tmp_path: Path) -> None:
    root = copy_euroc_excerpt(mh01, tmp_path / "mh01_8", n_frames=8)
    bag = write_bag_from_folder(root, tmp_path / "mh01_8.bag")
    calib = root / "mav0" / "cam0" / "sensor.yaml"
    with open_sequence(bag, calib=calib) as from_bag:
        folder = open_sequence(root)
        assert from_bag.raw_camera_model == "pinhole-radtan"
        assert_same_sequences(folder, from_bag)
        np.testing.assert_array_equal(from_bag.frame(5).image, folder.frame(5).image)
        np.testing.assert_array_equal(from_bag.frame(-1).image, folder.frame(7).image)
    sub = open_sequence(bag, calib=calib, start=2, stop=6, resize=(376, 240))
    assert_same_sequences(open_sequence(root, start=2, stop=6, resize=(376, 240)), sub)
    sub.close()


def test_synthetic_bag_round_trip_and_groundtruth(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=5, distortion=[-0.2, 0.05, 0.001, 0.0])
    bag = write_bag_from_folder(root, tmp_path / "s.bag", record_delay_ns=0)
    gt = root / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    with open_sequence(bag, calib=root / "mav0" / "cam0" / "sensor.yaml", groundtruth=gt) as b:
        assert_same_sequences(open_sequence(root), b)
        assert b.summary()["has_groundtruth"]


def test_bag_errors(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=4)
    calib = root / "mav0" / "cam0" / "sensor.yaml"
    bag = write_bag_from_folder(root, tmp_path / "s.bag")
    with pytest.raises(CalibrationError, match="no calibration"):
        open_sequence(bag)
    with pytest.raises(DataError, match="no topic '/cam1/image_raw'"):
        open_sequence(bag, calib=calib, image_topic="/cam1/image_raw")
    with pytest.raises(DataError, match="has type"):
        open_sequence(bag, calib=calib, image_topic="/imu0")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(DataError, match="ROS1 bag") as info:
        open_sequence(junk, calib=calib)
    assert info.value.path == junk
    swapped = write_bag_from_folder(root, tmp_path / "swapped.bag", swap_stamps=True)
    with pytest.raises(TimestampError, match="not increasing"):
        open_sequence(swapped, calib=calib)


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "bgr8", "rgb8"])
def test_image_encodings(tmp_path: Path, encoding: str) -> None:
    gray = np.random.default_rng(0).integers(0, 256, (6, 10), dtype=np.uint8)
    if encoding == "mono8":
        img, want = gray, gray
    elif encoding == "mono16":
        img, want = gray.astype(np.uint16) * 256 + 7, gray.astype(np.uint16) * 256 + 7
    else:
        bgr = np.dstack([gray, 255 - gray, gray // 2])
        img = bgr if encoding == "bgr8" else bgr[:, :, ::-1]
        want = bgr
    raw = TS.serialize_ros1(image_msg(5, img, encoding), IMAGE)
    msg = TS.deserialize_ros1(raw, IMAGE)
    np.testing.assert_array_equal(_image_array(msg, "x"), want)
