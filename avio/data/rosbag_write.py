"""ASL folders written as ROS 2 bags (sqlite3 or mcap), to try the bag reader and for its tests.

cam0 becomes ``sensor_msgs/msg/Image`` (or, ``compressed``, ``sensor_msgs/msg/CompressedImage``
holding the folder's PNG bytes unchanged), imu0 ``sensor_msgs/msg/Imu`` (as
:func:`read_imu_csv` reads it, repairs included) and the ground truth, when the folder has one,
``geometry_msgs/msg/PoseStamped``. Record times are the header stamps (the ASL timestamps).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

from avio.data.csv_io import read_groundtruth
from avio.data.images import read_png
from avio.data.rosbag import DEFAULT_IMAGE_TOPIC, DEFAULT_IMU_TOPIC, IMAGE_TYPES, IMU_TYPE
from avio.data.sequence import AslFolderSource, asl_mav0, find_groundtruth
from avio.errors import ConfigError, DataError
from avio.geometry.so3_np import matrix_to_quat_wxyz

STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
DEFAULT_GT_TOPIC = "/groundtruth/pose"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
#: rosbag2 metadata version 8, the one ROS 2 Jazzy writes (rosbags writes 8 or 9).
BAG_VERSION = 8

_TS = get_typestore(Stores.ROS2_HUMBLE)
_T = _TS.types
_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}
_ENCODINGS = {(np.dtype(np.uint8), 1): "mono8", (np.dtype(np.uint16), 1): "mono16",
              (np.dtype(np.uint8), 3): "bgr8", (np.dtype(np.uint8), 4): "bgra8"}


def _header(t_ns: int, frame: str) -> object:
    stamp = _T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    return _T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _encoding(image: np.ndarray, path: Path) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    enc = _ENCODINGS.get((image.dtype, channels))
    if enc is None:
        raise DataError(path, f"no ROS image encoding for {image.dtype} x {channels} channels")
    return enc


def _image_msg(t_ns: int, path: Path, compressed: bool) -> tuple[str, object]:
    """The message type and message of the image file ``path`` stamped ``t_ns``."""
    image = read_png(path)
    enc = _encoding(image, path)
    if compressed:
        fmt = _FORMATS.get(path.suffix.lower())
        if fmt is None:
            raise DataError(path, f"cannot store a {path.suffix!r} file as a CompressedImage")
        data = np.fromfile(path, dtype=np.uint8)
        return IMAGE_TYPES[1], _T[IMAGE_TYPES[1]](
            header=_header(t_ns, "cam0"), format=f"{enc}; {fmt} compressed", data=data)
    h, w = image.shape[:2]
    data = np.ascontiguousarray(image).view(np.uint8).reshape(-1)
    return IMAGE_TYPES[0], _T[IMAGE_TYPES[0]](
        header=_header(t_ns, "cam0"), height=h, width=w, encoding=enc, is_bigendian=0,
        step=data.size // h, data=data)


def _imu_msg(t_ns: int, gyro: np.ndarray, acc: np.ndarray) -> object:
    v3, zeros = _T["geometry_msgs/msg/Vector3"], np.zeros(9)
    return _T[IMU_TYPE](
        header=_header(t_ns, "imu0"),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=zeros, angular_velocity=v3(*map(float, gyro)),
        angular_velocity_covariance=zeros, linear_acceleration=v3(*map(float, acc)),
        linear_acceleration_covariance=zeros)


def _pose_msg(t_ns: int, p: np.ndarray, q_wxyz: np.ndarray) -> object:
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](*map(float, p)),
        orientation=_T["geometry_msgs/msg/Quaternion"](
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])))
    return _T[POSE_TYPE](header=_header(t_ns, "world"), pose=pose)


def write_ros2_bag(
    asl_folder: str | Path,
    out: str | Path,
    *,
    storage: str = "sqlite3",
    compressed: bool = False,
    image_topic: str = DEFAULT_IMAGE_TOPIC,
    imu_topic: str = DEFAULT_IMU_TOPIC,
    gt_topic: str | None = DEFAULT_GT_TOPIC,
) -> Path:
    """Write the ASL folder's cam0, imu0 and ground truth (unless ``gt_topic`` is None or the
    folder has none) as the ROS 2 bag folder ``out`` (which must not exist); returns ``out``."""
    if storage not in STORAGES:
        raise ConfigError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    out = Path(out)
    if out.exists():
        raise DataError(out, "exists already (a bag is written only to a new folder)")
    root = Path(asl_folder)
    source = AslFolderSource(root)
    imu = source.imu
    gt_path = find_groundtruth(asl_mav0(root)) if gt_topic is not None else None
    gt = read_groundtruth(gt_path) if gt_path is not None else None
    # (time, stream, index) of every message, so the bag is written in time order
    order = [(int(t), 0, k) for k, t in enumerate(source.times_ns.tolist())
             if k not in source.image_problems]
    order += [(int(t), 1, i) for i, t in enumerate(imu.t_ns.tolist())]
    if gt is not None:
        quats = matrix_to_quat_wxyz(gt.R_wb)
        order += [(int(t), 2, i) for i, t in enumerate(gt.t_ns.tolist())]
    order.sort()
    image_type = IMAGE_TYPES[1] if compressed else IMAGE_TYPES[0]
    try:
        with Writer(out, version=BAG_VERSION, storage_plugin=STORAGES[storage]) as writer:
            conns = [writer.add_connection(image_topic, image_type, typestore=_TS),
                     writer.add_connection(imu_topic, IMU_TYPE, typestore=_TS)]
            if gt is not None:
                conns.append(writer.add_connection(gt_topic, POSE_TYPE, typestore=_TS))
            for t, stream, i in order:
                if stream == 0:
                    msgtype, msg = _image_msg(t, Path(source.image_name(i)), compressed)
                elif stream == 1:
                    msgtype, msg = IMU_TYPE, _imu_msg(t, imu.gyro[i], imu.acc[i])
                else:
                    msgtype, msg = POSE_TYPE, _pose_msg(t, gt.p_wb[i], quats[i])
                writer.write(conns[stream], t, _TS.serialize_cdr(msg, msgtype))
    except WriterError as exc:
        raise DataError(out, f"cannot write the bag ({exc})") from None
    return out
