"""ROS bags through ``rosbags``' AnyReader: ROS1 ``.bag`` files (EuRoC, TUM-VI) and ROS 2 bags
(sqlite3 ``.db3`` or ``.mcap``: the folder with ``metadata.yaml``, or the storage file itself),
as a frame source with the ASL folder's interface.

Frame and IMU times are the messages' ``header.stamp`` (equal to the ASL timestamps in the
EuRoC and TUM-VI bags), not the bag's record times. Opening a bag reads the IMU topic whole and
the header of every image message (one pass over the image data, no pixel decoding); images are
decoded only when a frame is asked for. Images are ``sensor_msgs/msg/Image`` (mono8, 16-bit,
bgr8/rgb8, ...) or ``sensor_msgs/msg/CompressedImage`` (png, jpeg). A topic not named is the
bag's only topic of its kind (or the EuRoC name when there are several and it is among them).
The bag carries no calibration: it comes from the ``sensor.yaml`` or camchain passed to
:func:`avio.data.sequence.open_sequence`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import apsw
import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.typesys import Stores, get_typestore

from avio.data.images import to_gray8
from avio.data.types import GroundTruth, ImuSamples
from avio.errors import DataError, ImageError, TimestampError
from avio.geometry.so3_np import quat_wxyz_to_matrix

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
IMU_TYPE = "sensor_msgs/msg/Imu"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped",
              "nav_msgs/msg/Odometry")
ROS2_STORAGE_SUFFIXES = (".db3", ".mcap")
#: The EuRoC / TUM-VI topics, chosen when a bag has several of a kind and none was named.
DEFAULT_IMAGE_TOPIC = "/cam0/image_raw"
DEFAULT_IMU_TOPIC = "/imu0"

#: Message types of a ROS 2 bag that embeds no definitions (Humble's sqlite3 bags); the bag's
#: own definitions win when it has them (every ROS1 bag, mcap, Iron and later).
_ROS2_TYPES = get_typestore(Stores.ROS2_HUMBLE)
#: What a corrupt or truncated bag raises from rosbags, its sqlite3 (apsw) or its parsing.
_BAG_ERRORS = (AnyReaderError, Reader1Error, Reader2Error, apsw.Error, struct.error, EOFError,
               KeyError, IndexError, ValueError, OSError)


def bag_path(path: Path) -> Path | None:
    """The bag to open for ``path`` (a ROS1 ``.bag``, a ROS 2 bag folder, or a ``.db3`` /
    ``.mcap`` file, whose folder is opened when it holds ``metadata.yaml``), else None."""
    if path.is_dir():
        return path if (path / "metadata.yaml").is_file() else None
    suffix = path.suffix.lower()
    if suffix in ROS2_STORAGE_SUFFIXES:
        return path.parent if (path.parent / "metadata.yaml").is_file() else path
    return path if suffix == ".bag" else None


def _header_stamp_ns(raw: bytes | memoryview, cdr: bool) -> int:
    """``header.stamp`` of a serialised message that starts with a std_msgs/Header: ROS1 (seq,
    sec, nsec) or CDR (a 4-byte encapsulation header whose second byte is 1 for little-endian,
    then sec, nanosec)."""
    if cdr:
        sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    else:
        _, sec, nsec = struct.unpack_from("<III", raw, 0)
    return sec * 1_000_000_000 + nsec


def _stamp_ns(msg) -> int:  # noqa: ANN001 - any message with a std_msgs/Header
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _increasing(path: Path, topic: str, t: np.ndarray) -> None:
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise TimestampError(
            path,
            f"{topic}: header stamps not increasing at message {i + 1}: {t[i]} then {t[i + 1]}",
        )


class RosbagSource:
    """Images from ``image_topic`` and IMU from ``imu_topic`` of a ROS1 or ROS 2 bag (None: the
    bag's only topic of that kind)."""

    has_depth = False

    def __init__(
        self, path: str | Path, image_topic: str | None = None, imu_topic: str | None = None
    ) -> None:
        self.path = Path(path)
        self.imu_path = self.path
        self._cdr = self.path.suffix.lower() != ".bag"
        self._kind = "ROS 2" if self._cdr else "ROS1"
        self._reader: AnyReader | None = None
        try:
            self._reader = AnyReader([self.path], default_typestore=_ROS2_TYPES)
            self._reader.open()
        except (*_BAG_ERRORS, FileNotFoundError) as exc:
            self._reader = None
            raise DataError(self.path, f"not a readable {self._kind} bag ({exc})") from None
        try:
            self.image_topic, self._img_conns = self._connections(
                image_topic, IMAGE_TYPES, "image", "image_topic (--image-topic)",
                DEFAULT_IMAGE_TOPIC)
            self._img_type = self._img_conns[0].msgtype
            imu = self._connections(imu_topic, (IMU_TYPE,), "IMU", "imu_topic (--imu-topic)",
                                    DEFAULT_IMU_TOPIC)
            self.imu = self._read_imu(*imu)
            stamps, bag_times = [], []
            for _, t_bag, raw in self._reader.messages(connections=self._img_conns):
                stamps.append(_header_stamp_ns(raw, self._cdr))
                bag_times.append(t_bag)
            if not stamps:
                raise DataError(self.path, f"no messages on {self.image_topic}")
            self.times_ns = np.asarray(stamps, dtype=np.int64)
            self._bag_times = np.asarray(bag_times, dtype=np.int64)
            _increasing(self.path, self.image_topic, self.times_ns)
        except _BAG_ERRORS as exc:
            self.close()
            raise DataError(self.path, f"corrupt {self._kind} bag ({exc})") from None
        except BaseException:
            self.close()
            raise

    def _connections(self, topic: str | None, msgtypes: tuple[str, ...], kind: str, option: str,
                     default: str | None = None) -> tuple[str, list[Connection]]:
        """``topic`` (or the bag's one topic of ``msgtypes``) and its connections, or a
        DataError listing the bag's topics."""
        assert self._reader is not None
        conns = self._reader.connections
        listing = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in conns})) or "none"
        if topic is None:
            cands = sorted({c.topic for c in conns if c.msgtype in msgtypes})
            if len(cands) == 1:
                topic = cands[0]
            elif default in cands:
                topic = default
            elif not cands:
                raise DataError(self.path, f"no {kind} topic ({' or '.join(msgtypes)}); "
                                           f"topics: {listing}")
            else:
                raise DataError(self.path, f"{len(cands)} {kind} topics ({', '.join(cands)}): "
                                           f"choose one with {option}")
        mine = [c for c in conns if c.topic == topic]
        if not mine:
            raise DataError(self.path, f"no topic {topic!r} (topics: {listing})")
        if mine[0].msgtype not in msgtypes:
            raise DataError(self.path, f"{topic} has type {mine[0].msgtype}, expected "
                                       f"{' or '.join(msgtypes)}")
        return topic, mine

    def _messages(self, topic: str, conns: list[Connection]) -> Iterator:
        """The deserialised messages of ``conns`` in bag order (a DataError if there are none)."""
        assert self._reader is not None
        n = 0
        for conn, _, raw in self._reader.messages(connections=conns):
            n += 1
            yield self._reader.deserialize(raw, conn.msgtype)
        if n == 0:
            raise DataError(self.path, f"no messages on {topic}")

    def _read_imu(self, topic: str, conns: list[Connection]) -> ImuSamples:
        t, gyro, acc = [], [], []
        for msg in self._messages(topic, conns):
            t.append(_stamp_ns(msg))
            w, a = msg.angular_velocity, msg.linear_acceleration
            gyro.append((w.x, w.y, w.z))
            acc.append((a.x, a.y, a.z))
        t_ns = np.asarray(t, dtype=np.int64)
        _increasing(self.path, topic, t_ns)
        gyro_a, acc_a = np.asarray(gyro, dtype=np.float64), np.asarray(acc, dtype=np.float64)
        if not (np.all(np.isfinite(gyro_a)) and np.all(np.isfinite(acc_a))):
            raise DataError(self.path, f"{topic} contains NaN or infinite values")
        return ImuSamples(t_ns, gyro_a, acc_a)

    def read_groundtruth(self, topic: str) -> GroundTruth:
        """Body poses of a PoseStamped, TransformStamped or Odometry topic (Odometry's twist,
        in the body frame, gives the world velocity), as :func:`read_groundtruth` returns."""
        try:
            _, conns = self._connections(topic, POSE_TYPES, "pose", "gt_topic (--gt-topic)")
            msgtype = conns[0].msgtype
            transform, odometry = msgtype == POSE_TYPES[1], msgtype == POSE_TYPES[2]
            t, p, q, v = [], [], [], []
            for msg in self._messages(topic, conns):
                t.append(_stamp_ns(msg))
                if transform:
                    pos, rot = msg.transform.translation, msg.transform.rotation
                else:
                    pose = msg.pose.pose if odometry else msg.pose
                    pos, rot = pose.position, pose.orientation
                p.append((pos.x, pos.y, pos.z))
                q.append((rot.w, rot.x, rot.y, rot.z))
                if odometry:
                    lin = msg.twist.twist.linear
                    v.append((lin.x, lin.y, lin.z))
        except _BAG_ERRORS as exc:
            raise DataError(self.path, f"corrupt {self._kind} bag ({exc})") from None
        t_ns = np.asarray(t, dtype=np.int64)
        _increasing(self.path, topic, t_ns)
        p_a, q_a = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
        if not (np.all(np.isfinite(p_a)) and np.all(np.isfinite(q_a))
                and np.all(np.linalg.norm(q_a, axis=1) > 0)):
            raise DataError(self.path, f"{topic} contains NaN, infinite or zero quaternions")
        R = quat_wxyz_to_matrix(q_a)
        v_w = np.einsum("nij,nj->ni", R, np.asarray(v, dtype=np.float64)) if v else None
        return GroundTruth(t_ns, p_a, R, v_w)

    def image_name(self, k: int) -> str:
        return f"{self.path}:{self.image_topic}[{k}]"

    def _decode(self, k: int, raw: bytes | memoryview) -> np.ndarray:
        assert self._reader is not None
        name = self.image_name(k)
        try:
            msg = self._reader.deserialize(raw, self._img_type)
        except Exception as exc:  # noqa: BLE001 - any deserialisation failure means corrupt data
            raise ImageError(name, f"corrupt image message ({exc})") from None
        if self._img_type.endswith("CompressedImage"):
            image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ImageError(name, f"corrupt compressed image ({msg.format})")
            return to_gray8(image, name)
        return to_gray8(_image_array(msg, name), name)

    def read_image(self, k: int) -> np.ndarray:
        assert self._reader is not None
        t_bag = int(self._bag_times[k])
        for _, _, raw in self._reader.messages(
            connections=self._img_conns, start=t_bag, stop=t_bag + 1
        ):
            if _header_stamp_ns(raw, self._cdr) == self.times_ns[k]:
                return self._decode(k, raw)
        raise ImageError(self.image_name(k), "image message not found at its index time")

    def iter_images(self, ks: np.ndarray) -> Iterator[np.ndarray]:
        assert self._reader is not None
        if len(ks) == 0:
            return
        start = int(self._bag_times[ks[0]])
        wanted = iter(int(k) for k in ks)
        target = next(wanted)
        # index of the first message at time `start` (several may share it)
        k = int(np.searchsorted(self._bag_times, start, side="left"))
        for _, _, raw in self._reader.messages(connections=self._img_conns, start=start):
            if k == target:
                yield self._decode(k, raw)
                target = next(wanted, None)
                if target is None:
                    return
            k += 1

    def check_depth(self, ks: np.ndarray) -> None:
        pass  # no depth stream in bags

    def read_depth(self, k: int) -> np.ndarray:
        raise DataError(self.path, "ROS bags carry no depth stream here")

    def close(self) -> None:
        """Close the bag's files."""
        if self._reader is not None and self._reader.stack is not None:
            self._reader.close()


_ENCODINGS = {
    "mono8": (np.uint8, 1),
    "8uc1": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16uc1": (np.uint16, 1),
    "bgr8": (np.uint8, 3),
    "rgb8": (np.uint8, 3),
    "bgra8": (np.uint8, 4),
    "rgba8": (np.uint8, 4),
}


def _image_array(msg, name: str) -> np.ndarray:  # noqa: ANN001
    """Pixel array of a sensor_msgs/Image (BGR order for colour), checking sizes."""
    enc = msg.encoding.lower()
    if enc not in _ENCODINGS:
        raise ImageError(name, f"unsupported encoding {msg.encoding!r}")
    dtype, channels = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * channels * item or data.size < h * step:
        raise ImageError(name, f"image data of {data.size} bytes does not fit {w}x{h} step {step}")
    rows = data[: h * step].reshape(h, step)[:, : w * channels * item]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    image = np.ascontiguousarray(rows).view(dt).reshape(h, w, channels).astype(dtype)
    if enc.startswith("rgb"):
        image = image[:, :, [2, 1, 0] + ([3] if channels == 4 else [])]
    return image[:, :, 0] if channels == 1 else image
