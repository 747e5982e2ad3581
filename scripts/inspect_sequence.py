"""Summarise a sequence (ASL folder, ROS1 or ROS 2 bag): frames, rates, camera, ground truth.

python scripts/inspect_sequence.py PATH [--calib FILE] [--groundtruth FILE] [--json [PATH]]
python scripts/inspect_sequence.py BAG --calib FILE [--image-topic T] [--imu-topic T] [--gt-topic T]
python scripts/inspect_sequence.py --data PATH ...
"""

from __future__ import annotations

import argparse
import json
import sys

import _bootstrap  # noqa: F401

from avio.cli import add_bag_args, sequence_kwargs
from avio.data import open_sequence
from avio.data.sequence import DEFAULT_MAX_IMU_GAP_S
from avio.errors import AvioError
from avio.io_utils import atomic_write_text


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` → (width, height)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("path", nargs="?", help="ASL sequence folder (containing mav0), ROS1 .bag, "
                                            "ROS 2 bag folder or its .db3 / .mcap file")
    ap.add_argument("--data", help="the same as PATH (the option every script takes)")
    ap.add_argument("--calib", help="cam0 sensor.yaml or Kalibr camchain.yaml (needed for bags)")
    ap.add_argument("--camera-model", choices=("radtan", "equidistant"), help="distortion model")
    add_bag_args(ap, groundtruth=True)
    ap.add_argument("--imu-calib", help="IMU noise YAML (default: found beside the data)")
    ap.add_argument("--resize", type=parse_size, help="output size WIDTHxHEIGHT")
    ap.add_argument("--max-imu-gap", type=float, default=DEFAULT_MAX_IMU_GAP_S,
                    help="IMU gaps up to this many seconds are bridged, longer ones are an "
                         "error (default %(default)s)")
    ap.add_argument("--json", nargs="?", const="-", metavar="PATH",
                    help="print one JSON object; with PATH write it there instead")
    args = ap.parse_args(argv)
    if (args.path is None) == (args.data is None):
        ap.error("give the sequence once: PATH or --data PATH")
    args.path = args.path or args.data
    try:
        with open_sequence(
            args.path,
            calib=args.calib,
            camera_model=args.camera_model,
            imu_calib=args.imu_calib,
            resize=args.resize,
            max_imu_gap_s=args.max_imu_gap,
            **sequence_kwargs(args),
        ) as seq:
            info = seq.summary()
    except AvioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json == "-":
        print(json.dumps(info))
    elif args.json:
        atomic_write_text(args.json, json.dumps(info, indent=2) + "\n")
        print(format_summary(info))
    else:
        print(format_summary(info))
    return 0


def format_summary(info: dict) -> str:
    """A readable multi-line rendering of ``Sequence.summary()``."""
    w, h = info["resolution"]
    rw, rh = info["raw_resolution"]
    fx, fy, cx, cy = info["intrinsics"]
    lines = [
        f"sequence     {info['path']}",
        f"frames       {info['frames']} over {info['duration_s']:.2f} s "
        f"({info['frames_outside_imu']} outside the IMU span dropped, "
        f"{info['frames_skipped']} with an unusable image skipped)",
        f"camera       {info['camera_hz']:.3f} Hz, {info['camera_model']} {rw}x{rh} "
        f"-> pinhole {w}x{h} (fx {fx:.2f} fy {fy:.2f} cx {cx:.2f} cy {cy:.2f})",
        f"calibration  {info['calibration']}",
        f"imu          {info['imu_hz']:.3f} Hz, {info['imu_samples']} samples over the frames"
        + ("" if info["has_imu_noise"] else " (no noise model)"),
        f"depth        {'yes' if info['has_depth'] else 'no'}",
    ]
    if info["has_groundtruth"]:
        lines.append(
            f"ground truth {info['groundtruth']}, path length {info['path_length_m']:.3f} m"
            + (", with biases" if info["groundtruth_has_biases"] else "")
        )
    else:
        lines.append("ground truth none")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
