"""Replay an ASL folder (EuRoC, TUM-VI, synthetic) as a live sensor stream through
``avio.vio.StreamingVio``, the API a camera driver or a ROS node calls; writes a TUM trajectory.

IMU and image messages are merged in timestamp order, each image handed over after the IMU up
to its time; ``--delay N`` holds each image back by N more IMU samples (a camera pipeline's
latency) and ``--burst K`` hands the IMU over K samples at a time, so that images wait in the
stream's queue until the IMU covers them.

    python examples/stream_asl.py --data PATH --out trajectory.txt --delay 5
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from avio.data.default_sequence import ensure_default_sequence
from avio.data.sequence import AslFolderSource, find_calibration
from avio.eval.trajectory import write_tum
from avio.threads import set_threads
from avio.vio import StreamingVio, StreamResult


def messages(source: AslFolderSource, delay: int, burst: int
             ) -> Iterator[tuple[str, int, int]]:
    """("imu", first sample, last sample + 1) and ("image", index, 0) in arrival order."""
    imu_t, n_imu = source.imu.t_ns, len(source.imu)
    # image j arrives once the IMU samples up to its time, and `delay` more, have arrived
    arrives_after = np.searchsorted(imu_t, source.times_ns, side="right") + delay
    j = 0
    for k in range(0, n_imu + burst, burst):
        while j < len(source.times_ns) and arrives_after[j] <= k:
            yield "image", j, 0
            j += 1
        if k < n_imu:
            yield "imu", k, min(k + burst, n_imu)


def report(result: StreamResult) -> None:
    """Print every 20th frame's state (the callback a ROS node would publish from)."""
    if result.frame_id % 20 == 0:
        where = "" if result.p_wb is None else f" p_wb {np.round(result.p_wb, 3)}"
        print(f"frame {result.frame_id:4d}  {result.t_ns} ns  {result.status}{where}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="ASL folder (default: the built-in synthetic sequence)")
    ap.add_argument("--frontend", default="learned", choices=("learned", "klt"))
    ap.add_argument("--delay", type=int, default=0, help="IMU samples each image lags by")
    ap.add_argument("--burst", type=int, default=1, help="IMU samples per message")
    ap.add_argument("--max-frames", type=int, help="hand over only the first N images")
    ap.add_argument("--out", default="stream_trajectory.txt", help="TUM trajectory file")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    args = ap.parse_args()
    set_threads(args.threads)
    root = Path(args.data) if args.data else ensure_default_sequence()[0]
    source = AslFolderSource(root)  # the recording: image times, raw images, IMU
    vio = StreamingVio.from_calibration(find_calibration(root), frontend=args.frontend,
                                        on_result=report)
    vio.prepare()
    imu = source.imu
    for kind, a, b in messages(source, args.delay, args.burst):
        if kind == "imu":
            vio.add_imu_batch(imu.t_ns[a:b], imu.gyro[a:b], imu.acc[a:b])
        elif args.max_frames is None or a < args.max_frames:
            vio.add_image(int(source.times_ns[a]), source.read_image(a))
    print(f"initialisation: {vio.init}; {vio.queued} images left waiting for IMU")
    print(f"trajectory: {write_tum(args.out, *vio.trajectory())}")


if __name__ == "__main__":
    main()
