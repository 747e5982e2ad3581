"""ROS 2 bags (sqlite3, mcap): a bag written from an ASL folder reads back identical to it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import load_script
from helpers.asl import assert_same_sequences, make_asl
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from avio.data import open_sequence, read_groundtruth
from avio.data.rosbag_write import _header, _image_msg, _imu_msg, write_ros2_bag
from avio.data.sequence import AslFolderSource
from avio.errors import CalibrationError, ConfigError, DataError, TimestampError
from avio.eval.trajectory import read_tum, write_tum

REPO = Path(__file__).resolve().parents[1]
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
IMAGE, IMU = "sensor_msgs/msg/Image", "sensor_msgs/msg/Imu"
TF, ODOM = "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry"
STORAGE_FILE = {"sqlite3": "*.db3", "mcap": "*.mcap"}


@pytest.fixture(scope="module")
def asl(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_asl(tmp_path_factory.mktemp("asl") / "s", n_frames=6,
                    distortion=[-0.2, 0.05, 0.001, 0.0])


def _calib(root: Path) -> Path:
    return root / "mav0" / "cam0" / "sensor.yaml"


def assert_same_groundtruth(a, b) -> None:  # noqa: ANN001 - two GroundTruth
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.p_wb, b.p_wb)
    np.testing.assert_allclose(a.R_wb, b.R_wb, rtol=0, atol=1e-12)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("compressed", [False, True], ids=["raw", "png"])
def test_bag_reads_identical_to_folder(asl: Path, tmp_path: Path, storage: str,
                                       compressed: bool) -> None:
    bag = write_ros2_bag(asl, tmp_path / "bag", storage=storage, compressed=compressed)
    folder = open_sequence(asl)
    with open_sequence(bag, calib=_calib(asl), gt_topic="/groundtruth/pose") as b:
        assert_same_sequences(folder, b)
        np.testing.assert_array_equal(b.frame(-2).image, folder.frame(4).image)
        np.testing.assert_array_equal(b.image(3), folder.image(3))
        assert_same_groundtruth(folder.groundtruth, b.groundtruth)
        assert b.summary()["groundtruth"] == f"{bag}:/groundtruth/pose"
        assert b.summary()["path_length_m"] == folder.summary()["path_length_m"]
    # the storage file itself opens its folder; alone (no metadata.yaml) it still reads
    storage_file = next(bag.glob(STORAGE_FILE[storage]))
    with open_sequence(storage_file, calib=_calib(asl), start=1, stop=5) as b:
        assert b.path == bag and b.groundtruth is None
        assert_same_sequences(open_sequence(asl, start=1, stop=5), b)
    alone = tmp_path / f"alone{storage_file.suffix}"
    shutil.copy(storage_file, alone)
    with open_sequence(alone, calib=_calib(asl)) as b:
        assert_same_sequences(folder, b)


@pytest.mark.parametrize("kind", ["mono16", "bgr8"])
def test_16_bit_and_colour_images(asl: Path, tmp_path: Path, kind: str) -> None:
    """The writer picks the encoding of the PNGs; raw and png bags read as the folder does."""
    root = tmp_path / "asl"
    shutil.copytree(asl, root)
    for png in (root / "mav0" / "cam0" / "data").glob("*.png"):
        gray = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        img = gray.astype(np.uint16) * 257 if kind == "mono16" else np.dstack([gray, gray // 2,
                                                                              255 - gray])
        cv2.imwrite(str(png), img)
    folder = open_sequence(root)
    for compressed in (False, True):
        bag = write_ros2_bag(root, tmp_path / f"bag{compressed}", compressed=compressed)
        with open_sequence(bag, calib=_calib(root)) as b:
            assert_same_sequences(folder, b)
    msg = TS.deserialize_cdr(next(m for _, _, m in _raw_messages(tmp_path / "bagFalse")), IMAGE)
    assert msg.encoding == kind


def _raw_messages(bag: Path):  # noqa: ANN202 - rosbags' message tuples
    """The serialised messages of a bag's image topic."""
    with Reader(bag) as r:
        yield from r.messages([c for c in r.connections if c.msgtype == IMAGE])


def test_room_bag_keeps_the_poses_of_17_column_groundtruth(room_4s: Path,
                                                             tmp_path: Path) -> None:
    """The writer keeps the 17-column ground truth's poses (not its velocity and biases)."""
    bag = write_ros2_bag(room_4s, tmp_path / "room", storage="mcap", compressed=True)
    folder = open_sequence(room_4s, stop=10)
    with open_sequence(bag, calib=_calib(room_4s), gt_topic="/groundtruth/pose", stop=10) as b:
        assert_same_sequences(folder, b)
        assert folder.groundtruth.has_biases and not b.groundtruth.has_biases
        assert_same_groundtruth(folder.groundtruth, b.groundtruth)


def _pose_msgs(t_ns: int, p: np.ndarray, q_wxyz: np.ndarray, v_b: np.ndarray
               ) -> tuple[object, object]:
    """The pose as a TransformStamped and as an Odometry with body-frame velocity ``v_b``."""
    w, x, y, z = map(float, q_wxyz)
    quat = T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
    vec, point = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"]
    tf = T[TF](header=_header(t_ns, "world"), child_frame_id="body",
               transform=T["geometry_msgs/msg/Transform"](translation=vec(*map(float, p)),
                                                          rotation=quat))
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=point(*map(float, p)), orientation=quat),
        covariance=np.zeros(36))
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(*map(float, v_b)), angular=vec(0, 0, 0)),
        covariance=np.zeros(36))
    return tf, T[ODOM](header=_header(t_ns, "world"), child_frame_id="body", pose=pose,
                       twist=twist)


@pytest.fixture(scope="module")
def two_cameras(asl: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An mcap bag with two image topics, /imu0, and the ground truth as TransformStamped and
    Odometry (rotating poses, velocity (1, 2, 3) in the body frame)."""
    src = AslFolderSource(asl)
    gt = read_groundtruth(asl / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    angles = np.linspace(0.0, 1.0, len(gt))
    q = np.stack([np.cos(angles / 2), 0 * angles, 0 * angles, np.sin(angles / 2)], axis=1)
    bag = tmp_path_factory.mktemp("two") / "bag"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {name: w.add_connection(name, typ, typestore=TS) for name, typ in
                 (("/left/image", IMAGE), ("/right/image", IMAGE), ("/imu0", IMU),
                  ("/gt/tf", TF), ("/gt/odom", ODOM))}
        for k, t in enumerate(src.times_ns.tolist()):
            _, msg = _image_msg(t, Path(src.image_name(k)), compressed=False)
            for name in ("/left/image", "/right/image"):
                w.write(conns[name], t, TS.serialize_cdr(msg, IMAGE))
        for t, g, a in zip(src.imu.t_ns.tolist(), src.imu.gyro, src.imu.acc, strict=True):
            w.write(conns["/imu0"], t, TS.serialize_cdr(_imu_msg(t, g, a), IMU))
        for t, p, qk in zip(gt.t_ns.tolist(), gt.p_wb, q, strict=True):
            tf, odom = _pose_msgs(t, p, qk, np.array([1.0, 2.0, 3.0]))
            w.write(conns["/gt/tf"], t, TS.serialize_cdr(tf, TF))
            w.write(conns["/gt/odom"], t, TS.serialize_cdr(odom, ODOM))
    return bag


def test_topics_chosen_named_or_ambiguous(asl: Path, two_cameras: Path) -> None:
    calib = _calib(asl)
    with pytest.raises(DataError, match=r"2 image topics \(/left/image, /right/image\): choose "
                                        r"one with image_topic \(--image-topic\)") as info:
        open_sequence(two_cameras, calib=calib)
    assert info.value.path == two_cameras
    with open_sequence(two_cameras, calib=calib, image_topic="/right/image") as b:
        assert_same_sequences(open_sequence(asl), b)  # /imu0: the only IMU topic
    with pytest.raises(DataError, match=r"no topic '/cam0/image_raw' \(topics: /gt/odom "
                                        r"\(nav_msgs/msg/Odometry\), /gt/tf"):
        open_sequence(two_cameras, calib=calib, image_topic="/cam0/image_raw")
    with pytest.raises(DataError, match="/imu0 has type sensor_msgs/msg/Imu, expected "
                                        "geometry_msgs/msg/PoseStamped or"):
        open_sequence(two_cameras, calib=calib, image_topic="/left/image", gt_topic="/imu0")
    with pytest.raises(DataError, match="/gt/tf has type .*, expected sensor_msgs/msg/Image"):
        open_sequence(two_cameras, calib=calib, image_topic="/gt/tf")


def test_writer_topics_found_without_names(asl: Path, tmp_path: Path) -> None:
    bag = write_ros2_bag(asl, tmp_path / "bag", image_topic="/camera/image",
                         imu_topic="/vehicle/imu", gt_topic=None)
    with open_sequence(bag, calib=_calib(asl)) as b:
        assert_same_sequences(open_sequence(asl), b)
        assert b.groundtruth is None and b.imu_noise is not None  # beside the calibration
    with pytest.raises(DataError, match=r"no topic '/groundtruth/pose' \(topics: /camera/image "
                                        r"\(sensor_msgs/msg/Image\), /vehicle/imu"):
        open_sequence(bag, calib=_calib(asl), gt_topic="/groundtruth/pose")
    no_imu = tmp_path / "no_imu"
    with Writer(no_imu, version=8) as w:
        img = w.add_connection("/camera/image", IMAGE, typestore=TS)
        t = int(AslFolderSource(asl).times_ns[0])
        w.write(img, t, TS.serialize_cdr(_image_msg(t, next((asl / "mav0" / "cam0" / "data")
                                                            .glob("*.png")), False)[1], IMAGE))
    with pytest.raises(DataError, match=r"no IMU topic \(sensor_msgs/msg/Imu\); topics: "
                                        r"/camera/image \(sensor_msgs/msg/Image\)$"):
        open_sequence(no_imu, calib=_calib(asl))


def test_groundtruth_from_transform_odometry_and_tum(asl: Path, two_cameras: Path,
                                                     tmp_path: Path) -> None:
    calib = _calib(asl)
    kw = {"calib": calib, "image_topic": "/left/image"}
    with open_sequence(two_cameras, gt_topic="/gt/tf", **kw) as b:
        tf = b.groundtruth
    with open_sequence(two_cameras, gt_topic="/gt/odom", **kw) as b:
        odom = b.groundtruth
    gt = read_groundtruth(asl / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    np.testing.assert_array_equal(tf.t_ns, gt.t_ns)
    np.testing.assert_array_equal(tf.p_wb, gt.p_wb)
    assert tf.v_w is None and odom.v_w is not None
    assert_same_groundtruth(tf, odom)
    angle = np.arctan2(tf.R_wb[:, 1, 0], tf.R_wb[:, 0, 0])
    np.testing.assert_allclose(angle, np.linspace(0.0, 1.0, len(gt)), atol=1e-12)
    np.testing.assert_allclose(odom.v_w, tf.R_wb @ np.array([1.0, 2.0, 3.0]), atol=1e-12)
    # a TUM file as the bag's ground truth (times in seconds: equal to ~1 us)
    tum = write_tum(tmp_path / "gt.txt", tf.t_ns, tf.p_wb, tf.R_wb)
    with open_sequence(two_cameras, groundtruth=tum, **kw) as b:
        np.testing.assert_allclose(b.groundtruth.t_ns, tf.t_ns, rtol=0, atol=1000)
        np.testing.assert_allclose(b.groundtruth.R_wb, tf.R_wb, atol=1e-6)
    with pytest.raises(ConfigError, match="give the ground truth once"):
        open_sequence(two_cameras, groundtruth=tum, gt_topic="/gt/tf", **kw)


def test_bag_errors_name_the_bag(asl: Path, tmp_path: Path) -> None:
    calib = _calib(asl)
    for storage in ("sqlite3", "mcap"):
        bag = write_ros2_bag(asl, tmp_path / storage, storage=storage)
        with pytest.raises(CalibrationError, match="no calibration"):
            open_sequence(bag)
        data = next(bag.glob(STORAGE_FILE[storage]))
        raw = data.read_bytes()
        data.write_bytes(raw[: len(raw) // 2])  # truncated, as a recording cut off
        with pytest.raises(DataError, match="ROS 2 bag") as info:
            open_sequence(bag, calib=calib)
        assert info.value.path == bag
        data.write_bytes(b"\0" * 4096)
        with pytest.raises(DataError, match="ROS 2 bag") as info:
            open_sequence(data, calib=calib)
        assert info.value.path == bag
    bad = tmp_path / "sqlite3" / "metadata.yaml"
    bad.write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(DataError, match="not a readable ROS 2 bag"):
        open_sequence(bad.parent, calib=calib)
    other = tmp_path / "notes.txt"
    other.write_text("x")
    with pytest.raises(DataError, match=r"expected an ASL folder, a ROS 2 bag folder"):
        open_sequence(other, calib=calib)
    with pytest.raises(DataError, match="exists already"):
        write_ros2_bag(asl, tmp_path / "mcap")
    with pytest.raises(ConfigError, match="storage must be one of sqlite3, mcap"):
        write_ros2_bag(asl, tmp_path / "new", storage="zip")


def test_imu_stamps_must_increase(asl: Path, tmp_path: Path) -> None:
    src = AslFolderSource(asl)
    bag = tmp_path / "bag"
    with Writer(bag, version=8) as w:
        img = w.add_connection("/cam0/image_raw", IMAGE, typestore=TS)
        imu = w.add_connection("/imu0", IMU, typestore=TS)
        for k, t in enumerate(src.times_ns.tolist()):
            w.write(img, t, TS.serialize_cdr(_image_msg(t, Path(src.image_name(k)), False)[1],
                                             IMAGE))
        t_imu = src.imu.t_ns.tolist()
        t_imu[3], t_imu[4] = t_imu[4], t_imu[3]
        for i, t in enumerate(t_imu):
            msg = _imu_msg(t, src.imu.gyro[i], src.imu.acc[i])
            w.write(imu, int(src.imu.t_ns[i]), TS.serialize_cdr(msg, IMU))
    with pytest.raises(TimestampError, match="/imu0: header stamps not increasing at message 4"):
        open_sequence(bag, calib=_calib(asl))


def test_inspect_and_convert_scripts(asl: Path, tmp_path: Path) -> None:
    convert = load_script("asl_to_rosbag")
    assert convert.main(["--data", str(asl), "--out", str(tmp_path / "b"), "--storage",
                         "mcap", "--compressed"]) == 0
    inspect = load_script("inspect_sequence")
    out = tmp_path / "info.json"
    assert inspect.main([str(tmp_path / "b"), "--calib", str(_calib(asl)), "--gt-topic",
                         "/groundtruth/pose", "--json", str(out)]) == 0
    info = json.loads(out.read_text())
    assert info["frames"] == 6 and info["has_groundtruth"]
    assert info["groundtruth"].endswith("b:/groundtruth/pose")


@pytest.mark.slow
def test_run_sequence_on_a_bag_equals_the_folder(room_4s: Path, tmp_path: Path) -> None:
    """The main job on an mcap bag of compressed images: the same trajectory and ATE."""
    bag = write_ros2_bag(room_4s, tmp_path / "room_bag", storage="mcap", compressed=True)
    common = ["--max-frames", "40", "--no-plot", "--no-progress", "--threads", "1"]
    runs = {"folder": ["--data", str(room_4s)],
            "bag": ["--data", str(bag), "--calib", str(_calib(room_4s)),
                    "--gt-topic", "/groundtruth/pose"]}
    for name, args in runs.items():
        p = subprocess.run([sys.executable, "scripts/run_sequence.py", *args, *common, "--out",
                            str(tmp_path / name)], cwd=REPO, capture_output=True, text=True,
                           timeout=300)
        assert p.returncode == 0, p.stderr
    a, b = (read_tum(tmp_path / n / "trajectory.txt") for n in runs)
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.p_wb, b.p_wb)
    np.testing.assert_array_equal(a.R_wb, b.R_wb)
    sa, sb = (json.loads((tmp_path / n / "summary.json").read_text()) for n in runs)
    assert sa["ate_rmse_se3_m"] is not None and sa["ate_rmse_se3_m"] == sb["ate_rmse_se3_m"]
