"""ROS1 bags (EuRoC, TUM-VI) through ``rosbags``: a frame source with the ASL folder's interface.

Frame and IMU times are the messages' ``header.stamp`` (equal to the ASL timestamps in the
EuRoC and TUM-VI bags), not the bag's record times. Opening a bag reads the IMU topic whole and
the header of every image message (one pass over the image data, no pixel decoding); images are
decoded only when a frame is asked for. The bag carries no calibration: it comes from the
``sensor.yaml`` or camchain passed to :func:`avio.data.sequence.open_sequence`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Reader, ReaderError
from rosbags.typesys import Stores, get_typestore

from avio.data.images import to_gray8
from avio.data.types import ImuSamples
from avio.errors import DataError, ImageError, TimestampError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
IMU_TYPE = "sensor_msgs/msg/Imu"

_TYPESTORE = get_typestore(Stores.ROS1_NOETIC)


def _header_stamp_ns(raw: bytes | memoryview) -> int:
    """``header.stamp`` of a ROS1-serialised message that starts with a std_msgs/Header."""
    _, sec, nsec = struct.unpack_from("<III", raw, 0)
    return sec * 1_000_000_000 + nsec


def _increasing(path: Path, topic: str, t: np.ndarray) -> None:
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise TimestampError(
            path,
            f"{topic}: header stamps not increasing at message {i + 1}: {t[i]} then {t[i + 1]}",
        )


class RosbagSource:
    """Images from ``image_topic`` and IMU from ``imu_topic`` of a ROS1 bag."""

    has_depth = False

    def __init__(
        self, path: str | Path, image_topic: str = "/cam0/image_raw", imu_topic: str = "/imu0"
    ) -> None:
        self.path = Path(path)
        self.imu_path = self.path
        self.image_topic = image_topic
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except (ReaderError, OSError, struct.error, ValueError) as exc:
            raise DataError(self.path, f"not a readable ROS1 bag ({exc})") from None
        try:
            self._img_conn = self._connection(image_topic, IMAGE_TYPES)
            imu_conn = self._connection(imu_topic, (IMU_TYPE,))
            self.imu = self._read_imu(imu_conn, imu_topic)
            stamps, bag_times = [], []
            for _, t_bag, raw in self._reader.messages(connections=[self._img_conn]):
                stamps.append(_header_stamp_ns(raw))
                bag_times.append(t_bag)
        except (ReaderError, struct.error) as exc:
            self.close()
            raise DataError(self.path, f"corrupt ROS1 bag ({exc})") from None
        except BaseException:
            self.close()
            raise
        if not stamps:
            self.close()
            raise DataError(self.path, f"no messages on {image_topic}")
        self.times_ns = np.asarray(stamps, dtype=np.int64)
        self._bag_times = np.asarray(bag_times, dtype=np.int64)
        try:
            _increasing(self.path, image_topic, self.times_ns)
        except TimestampError:
            self.close()
            raise

    def _connection(self, topic: str, msgtypes: tuple[str, ...]):  # noqa: ANN202
        conns = [c for c in self._reader.connections if c.topic == topic]
        if not conns:
            topics = sorted({c.topic for c in self._reader.connections})
            raise DataError(self.path, f"no topic {topic!r} (topics: {topics})")
        conn = conns[0]
        if conn.msgtype not in msgtypes:
            raise DataError(self.path, f"{topic} has type {conn.msgtype}, expected {msgtypes}")
        return conn

    def _read_imu(self, conn, topic: str) -> ImuSamples:  # noqa: ANN001
        t, gyro, acc = [], [], []
        for _, _, raw in self._reader.messages(connections=[conn]):
            msg = _TYPESTORE.deserialize_ros1(raw, conn.msgtype)
            t.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            w, a = msg.angular_velocity, msg.linear_acceleration
            gyro.append((w.x, w.y, w.z))
            acc.append((a.x, a.y, a.z))
        if not t:
            raise DataError(self.path, f"no messages on {topic}")
        t_ns = np.asarray(t, dtype=np.int64)
        _increasing(self.path, topic, t_ns)
        gyro_a, acc_a = np.asarray(gyro, dtype=np.float64), np.asarray(acc, dtype=np.float64)
        if not (np.all(np.isfinite(gyro_a)) and np.all(np.isfinite(acc_a))):
            raise DataError(self.path, f"{topic} contains NaN or infinite values")
        return ImuSamples(t_ns, gyro_a, acc_a)

    def image_name(self, k: int) -> str:
        return f"{self.path}:{self.image_topic}[{k}]"

    def _decode(self, k: int, raw: bytes | memoryview) -> np.ndarray:
        name = self.image_name(k)
        try:
            msg = _TYPESTORE.deserialize_ros1(raw, self._img_conn.msgtype)
        except Exception as exc:  # noqa: BLE001 - any deserialisation failure means corrupt data
            raise ImageError(name, f"corrupt image message ({exc})") from None
        if self._img_conn.msgtype.endswith("CompressedImage"):
            image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ImageError(name, f"corrupt compressed image ({msg.format})")
            return to_gray8(image, name)
        return to_gray8(_image_array(msg, name), name)

    def read_image(self, k: int) -> np.ndarray:
        t_bag = int(self._bag_times[k])
        for _, _, raw in self._reader.messages(
            connections=[self._img_conn], start=t_bag, stop=t_bag + 1
        ):
            if _header_stamp_ns(raw) == self.times_ns[k]:
                return self._decode(k, raw)
        raise ImageError(self.image_name(k), "image message not found at its index time")

    def iter_images(self, ks: np.ndarray) -> Iterator[np.ndarray]:
        if len(ks) == 0:
            return
        start = int(self._bag_times[ks[0]])
        wanted = iter(int(k) for k in ks)
        target = next(wanted)
        # index of the first message at time `start` (several may share it)
        k = int(np.searchsorted(self._bag_times, start, side="left"))
        for _, _, raw in self._reader.messages(connections=[self._img_conn], start=start):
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
        """Close the bag file."""
        if getattr(self, "_reader", None) is not None and self._reader.bio is not None:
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
