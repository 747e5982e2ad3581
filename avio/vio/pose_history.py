"""Poses of every tracked frame, including those that left the window.

A keyframe that leaves the window keeps its last optimised pose. A frame dropped as a
non-keyframe is stored relative to its predecessor in the window (as DPVO does), so that
later corrections of that keyframe move it too.
"""

from __future__ import annotations

import numpy as np
import torch

from avio.geometry import se3


class PoseHistory:
    """Absolute and relative pose records, resolved into one trajectory on demand."""

    def __init__(self) -> None:
        self.t_ns: dict[int, int] = {}
        self.absolute: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        self.relative: dict[int, tuple[int, torch.Tensor, torch.Tensor]] = {}

    def set_absolute(self, frame_id: int, t_ns: int, R: torch.Tensor, t: torch.Tensor) -> None:
        """Final pose T_wb of a frame (replacing a relative record of it)."""
        self.t_ns[frame_id] = int(t_ns)
        self.relative.pop(frame_id, None)
        self.absolute[frame_id] = (R.detach().clone(), t.detach().clone())

    def set_relative(self, frame_id: int, t_ns: int, ref_id: int, R_ref: torch.Tensor,
                     t_ref: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> None:
        """Pose of ``frame_id`` as T_ref^-1 T (``ref_id`` must be resolvable later)."""
        self.t_ns[frame_id] = int(t_ns)
        dR, dt = se3.between(R_ref, t_ref, R, t)
        self.relative[frame_id] = (int(ref_id), dR.detach().clone(), dt.detach().clone())

    def resolve(self, frame_id: int, window: dict[int, tuple[torch.Tensor, torch.Tensor]]
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose of ``frame_id``; ``window`` holds the current poses of frames still tracked."""
        if frame_id in window:
            return window[frame_id]
        if frame_id in self.absolute:
            return self.absolute[frame_id]
        ref, dR, dt = self.relative[frame_id]
        R_ref, t_ref = self.resolve(ref, window)
        return se3.compose(R_ref, t_ref, dR, dt)

    def trajectory(self, window: dict[int, tuple[torch.Tensor, torch.Tensor]],
                   window_t_ns: dict[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns (N,), p_wb (N,3), R_wb (N,3,3)) of every frame, in time order."""
        times = {**self.t_ns, **window_t_ns}
        ids = sorted(times, key=lambda i: times[i])
        if not ids:
            return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3, 3))
        poses = [self.resolve(i, window) for i in ids]
        t_ns = np.array([times[i] for i in ids], dtype=np.int64)
        p = torch.stack([q[1] for q in poses]).numpy()
        R = torch.stack([q[0] for q in poses]).numpy()
        return t_ns, p, R
