"""Raw IMU of every tracked frame, so any interval between two window frames can be cut again.

Each frame brings the samples from the previous frame to itself (``Frame.imu``, both ends
interpolated, consecutive intervals sharing their boundary sample). The interval between two
keyframes is the merge of the frames' intervals in between, taken from the raw samples, so that
removing a keyframe re-preintegrates the merged interval (docs/conventions.md: never compose two
preintegrations).
"""

from __future__ import annotations

from functools import reduce

import numpy as np

from avio.data.types import ImuSamples
from avio.errors import DataError
from avio.imu.preintegration import intervals_from_samples, merge_samples


class ImuBuffer:
    """Per-frame raw IMU intervals keyed by frame id (increasing), pruned as frames retire."""

    def __init__(self) -> None:
        self._by_frame: dict[int, ImuSamples] = {}
        self._cache: dict[tuple[int, int], ImuSamples] = {}

    def add(self, frame_id: int, samples: ImuSamples) -> None:
        """Record the samples leading up to ``frame_id`` (from the previous frame)."""
        if self._by_frame and frame_id <= max(self._by_frame):
            raise DataError("<imu>", f"frame {frame_id} is not after the previous frame")
        if len(samples) == 0:
            raise DataError("<imu>", f"frame {frame_id} brings no IMU sample")
        self._by_frame[int(frame_id)] = samples

    def discard(self, frame_id: int) -> None:
        """Forget the newest frame's interval, as if it had never been added (its image could
        not be read; the caller hands its samples on with the next frame)."""
        if not self._by_frame or int(frame_id) != max(self._by_frame):
            raise DataError("<imu>", f"frame {frame_id} is not the newest frame")
        del self._by_frame[int(frame_id)]
        self._cache = {k: v for k, v in self._cache.items() if k[1] != int(frame_id)}

    def between(self, a: int, b: int) -> ImuSamples:
        """Raw samples from frame ``a`` to frame ``b`` (a < b), boundary samples included once."""
        key = (int(a), int(b))
        if key in self._cache:
            return self._cache[key]
        ids = sorted(f for f in self._by_frame if a < f <= b)
        start = self._by_frame.get(int(a))
        if not ids or start is None or int(self._by_frame[ids[0]].t_ns[0]) != int(start.t_ns[-1]):
            raise DataError("<imu>", f"no IMU recorded between frames {a} and {b}")
        out = reduce(merge_samples, (self._by_frame[f] for f in ids))
        self._cache[key] = out
        return out

    def since(self, a: int, b: int) -> ImuSamples:
        """Samples from frame ``a``'s own interval start through frame ``b`` (a <= b)."""
        first = self._by_frame[int(a)]
        return first if a == b else merge_samples(first, self.between(a, b))

    def recent(self, frame_id: int, seconds: float) -> ImuSamples:
        """The samples of the last ``seconds`` up to ``frame_id`` (whole frame intervals)."""
        ids = sorted(f for f in self._by_frame if f <= frame_id)
        end = int(self._by_frame[ids[-1]].t_ns[-1])
        start_id = ids[-1]
        for f in reversed(ids):
            start_id = f
            if end - int(self._by_frame[f].t_ns[0]) >= seconds * 1e9:
                break
        return self.since(start_id, ids[-1])

    def prune_before(self, frame_id: int) -> None:
        """Forget the intervals of frames before ``frame_id`` (they left the window)."""
        for f in [f for f in self._by_frame if f < frame_id]:
            del self._by_frame[f]
        self._cache = {k: v for k, v in self._cache.items() if k[0] >= frame_id}

    def prune_older_than(self, t_ns: int) -> None:
        """Forget the intervals that end before ``t_ns``."""
        old = [f for f, s in self._by_frame.items() if int(s.t_ns[-1]) < t_ns]
        if old:
            self.prune_before(max(old) + 1)

    def __contains__(self, frame_id: int) -> bool:
        return int(frame_id) in self._by_frame


def padded_intervals(intervals: list[ImuSamples]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                           np.ndarray]:
    """``intervals_from_samples`` as the float64 numpy arrays a Window stores."""
    return tuple(x.numpy() for x in intervals_from_samples(intervals))  # type: ignore[return-value]
