"""Convert an ASL folder (cam0, imu0, ground truth) to a ROS 2 bag, to try avio on bags.

  python scripts/asl_to_rosbag.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 \\
      --out outputs/mh01_mcap --storage mcap --compressed
  python scripts/run_sequence.py --data outputs/mh01_mcap --gt-topic /groundtruth/pose \\
      --calib ../shared/data/euroc/MH_01_easy_frames_100-699/mav0/cam0/sensor.yaml

Topics: cam0 on --image-topic (sensor_msgs/msg/Image, or CompressedImage holding the PNG files
unchanged with --compressed), imu0 on --imu-topic, the ground truth as PoseStamped on --gt-topic.
"""

from __future__ import annotations

import argparse
import json
import sys

from avio.cli import run_main
from avio.data.rosbag import DEFAULT_IMAGE_TOPIC, DEFAULT_IMU_TOPIC
from avio.data.rosbag_write import DEFAULT_GT_TOPIC, STORAGES, write_ros2_bag


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="ASL sequence folder (containing mav0)")
    ap.add_argument("--out", required=True, help="the bag folder to write (must not exist)")
    ap.add_argument("--storage", choices=tuple(STORAGES), default="sqlite3",
                    help="rosbag2 storage (default %(default)s)")
    ap.add_argument("--compressed", action="store_true",
                    help="images as sensor_msgs/msg/CompressedImage (the PNG files' bytes)")
    ap.add_argument("--image-topic", default=DEFAULT_IMAGE_TOPIC, help="default %(default)s")
    ap.add_argument("--imu-topic", default=DEFAULT_IMU_TOPIC, help="default %(default)s")
    ap.add_argument("--gt-topic", default=DEFAULT_GT_TOPIC, help="default %(default)s")
    ap.add_argument("--no-groundtruth", action="store_true", help="leave the ground truth out")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    out = write_ros2_bag(a.data, a.out, storage=a.storage, compressed=a.compressed,
                         image_topic=a.image_topic, imu_topic=a.imu_topic,
                         gt_topic=None if a.no_groundtruth else a.gt_topic)
    size = sum(f.stat().st_size for f in out.iterdir())
    print(json.dumps({"bag": str(out), "storage": a.storage, "compressed": a.compressed,
                      "megabytes": round(size / 2**20, 1)}))
    return 0


def cli() -> None:
    """Console entry point ``avio-asl-to-rosbag``."""
    sys.exit(run_main(main))
