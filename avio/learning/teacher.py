"""A teacher with more information than the sliding window: the whole pass, smoothed.

The window's own solution teaches the network to repeat its prediction (docs/online_learning.md,
"echo"). This records every solved VIO round of a tracked pass (:class:`WindowRecorder`: each
frame's last state, each patch's last inverse depth, each edge's last target and weight, each
interval's raw IMU), solves all of it at once (``avio.backend.batch_smoother``), and hands the
smoothed states back as targets (:class:`SmoothingTeacher`): an edge's target is the
reprojection of its patch through the smoothed poses and depth, and the IMU loss scores the
smoothed states of an interval. A patch the pass did not record (another epoch's patch choice)
gets its inverse depth fitted to its own matches under the smoothed poses: the teacher then
gives the epipolar constraint of the smoothed trajectory.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from avio.backend.batch_smoother import SmootherConfig, SmoothResult, smooth_batch
from avio.backend.problem import SolveConfig
from avio.backend.window import ImuConfig, Window
from avio.errors import DataError
from avio.geometry.projection import reproject

log = logging.getLogger(__name__)

# a patch is its source frame and its centre in 1/1000 px (the tracker samples whole pixels)
PatchKey = tuple[int, int, int]
MIN_INV_DEPTH, MAX_INV_DEPTH = 1e-3, 50.0


def patch_keys(frame_ids: np.ndarray, uv: np.ndarray) -> list[PatchKey]:
    """The keys of patches with source frame ids (P,) and centres (P,2)."""
    q = np.rint(np.asarray(uv, dtype=np.float64) * 1000.0).astype(np.int64)
    return list(zip(np.asarray(frame_ids, dtype=np.int64).tolist(), q[:, 0].tolist(),
                    q[:, 1].tolist(), strict=True))


@dataclass
class _FrameRecord:
    t_ns: int
    R: np.ndarray
    t: np.ndarray
    v: np.ndarray
    ba: np.ndarray
    bg: np.ndarray
    bpa: np.ndarray
    bpg: np.ndarray
    still: bool


class WindowRecorder:
    """Every solved VIO round of one pass, kept as its last value per frame, patch and edge.

    Use it as the pass's ``on_frame`` listener: on its first call it registers itself with the
    tracker's ``solved_listeners`` (called after every accepted window solution)."""

    def __init__(self) -> None:
        self.frames: dict[int, _FrameRecord] = {}
        self.patches: dict[PatchKey, tuple[float, float, float]] = {}  # (inv depth, u, v)
        self.edges: dict[tuple[PatchKey, int], tuple[np.ndarray, np.ndarray]] = {}
        self.intervals: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.solve: SolveConfig | None = None
        self.window_meta: dict | None = None
        self._tracker: object | None = None  # the tracker recorded, once attached

    def on_frame(self, _i: int, tracker: object) -> None:
        """Register with ``tracker`` once (a VIO tracker; anything else is not recorded)."""
        if self._tracker is None and hasattr(tracker, "solved_listeners"):
            tracker.solved_listeners.append(self.record)
            self._tracker = tracker

    def record(self, frame_ids: list[int], window: Window, out: Window) -> None:
        """Keep the round's solution ``out`` of ``window`` (frames ``frame_ids``) and the
        tracker's solve config of that round (its gauge priors follow the initialisation)."""
        self.solve = self._tracker.solve_cfg
        ids = np.asarray(frame_ids, dtype=np.int64)
        zv = window.zero_velocity
        for k, fid in enumerate(ids.tolist()):
            self.frames[fid] = _FrameRecord(
                int(window.t_ns[k]), out.R_wb[k].copy(), out.t_wb[k].copy(), out.v_w[k].copy(),
                out.bias_acc[k].copy(), out.bias_gyro[k].copy(), window.bias_pred_acc[k].copy(),
                window.bias_pred_gyro[k].copy(), bool(zv[k]) if zv is not None else False)
        for k in range(len(ids) - 1):
            pair = (int(ids[k]), int(ids[k + 1]))
            if pair not in self.intervals:
                m = window.imu_mask[k]
                self.intervals[pair] = (window.imu_acc[k][m].copy(), window.imu_gyro[k][m].copy(),
                                        window.imu_dt[k][m].copy())
        keys = patch_keys(ids[window.patch_frame], window.patch_uv)
        self.patches.update(zip(keys, zip(out.inv_depth.tolist(), *window.patch_uv.T.tolist(),
                                          strict=True), strict=True))
        dst = ids[window.edge_dst].tolist()
        for e, (p, j) in enumerate(zip(window.edge_patch.tolist(), dst, strict=True)):
            self.edges[(keys[p], j)] = (window.target_uv[e].copy(), window.weight[e].copy())
        if self.window_meta is None:
            self.window_meta = {"intrinsics": window.intrinsics.copy(),
                                "image_size": window.image_size.copy(),
                                "T_bc": window.T_bc.copy(), "imu": window.imu}

    def chain(self) -> list[int]:
        """The longest run of recorded frames joined by recorded IMU intervals (a lost track
        and re-initialisation break the chain)."""
        ids = sorted(self.frames)
        best, run = [], ids[:1]
        for a, b in zip(ids[:-1], ids[1:], strict=True):
            if (a, b) in self.intervals:
                run.append(b)
            else:
                best, run = max(best, run, key=len), [b]
        return max(best, run, key=len)

    def batch_window(self) -> tuple[Window, list[int], list[PatchKey]]:
        """The whole recorded pass as one Window (every frame of :meth:`chain`, every patch
        of those frames with an edge into them), its frame ids and its patches' keys."""
        if self.window_meta is None or self.solve is None:
            raise DataError("<pass>", "the pass solved no VIO window: nothing to smooth")
        ids = self.chain()
        if len(ids) < 2:
            raise DataError("<pass>", "the pass recorded fewer than two connected keyframes")
        index = {f: k for k, f in enumerate(ids)}
        keys = sorted(key for key in self.patches if key[0] in index)
        p_index = {key: p for p, key in enumerate(keys)}
        edges = sorted(((p_index[key], index[j], tw) for (key, j), tw in self.edges.items()
                        if key in p_index and j in index), key=lambda e: (e[0], e[1]))
        used = sorted({p for p, _, _ in edges})
        remap = {p: i for i, p in enumerate(used)}
        keys = [keys[p] for p in used]
        st = [self.frames[f] for f in ids]
        stack = lambda name: np.stack([getattr(s, name) for s in st])  # noqa: E731
        ivs = [self.intervals[(a, b)] for a, b in zip(ids[:-1], ids[1:], strict=True)]
        N = max(max(len(dt) for _, _, dt in ivs), 1)
        acc, gyro = np.zeros((len(ivs), N, 3)), np.zeros((len(ivs), N, 3))
        dt, mask = np.ones((len(ivs), N)), np.zeros((len(ivs), N), dtype=bool)
        for k, (a, g, d) in enumerate(ivs):
            acc[k, :len(d)], gyro[k, :len(d)], dt[k, :len(d)], mask[k, :len(d)] = a, g, d, True
        meta = self.window_meta
        window = Window(
            t_ns=np.array([s.t_ns for s in st], dtype=np.int64), R_wb=stack("R"),
            t_wb=stack("t"), v_w=stack("v"), bias_acc=stack("ba"), bias_gyro=stack("bg"),
            inv_depth=np.array([self.patches[k][0] for k in keys], dtype=np.float64),
            patch_uv=np.array([self.patches[k][1:] for k in keys],
                              dtype=np.float64).reshape(-1, 2),
            patch_frame=np.array([index[k[0]] for k in keys], dtype=np.int64),
            edge_patch=np.array([remap[p] for p, _, _ in edges], dtype=np.int64),
            edge_dst=np.array([j for _, j, _ in edges], dtype=np.int64),
            target_uv=np.array([tw[0] for _, _, tw in edges]).reshape(-1, 2),
            weight=np.array([tw[1] for _, _, tw in edges]).reshape(-1, 2),
            intrinsics=meta["intrinsics"], image_size=meta["image_size"], T_bc=meta["T_bc"],
            imu_acc=acc, imu_gyro=gyro, imu_dt=dt, imu_mask=mask,
            bias_pred_acc=stack("bpa"), bias_pred_gyro=stack("bpg"),
            imu=meta["imu"] if isinstance(meta["imu"], ImuConfig) else ImuConfig(),
            zero_velocity=np.array([s.still for s in st], dtype=bool))
        window.validate("<pass>")
        return window, ids, keys


class SmoothingTeacher:
    """Targets from a smoothed pass: reprojections through its states (see the module)."""

    def __init__(self, window: Window, frame_ids: list[int], keys: list[PatchKey]) -> None:
        self.window = window
        self.frame_index = {int(f): k for k, f in enumerate(frame_ids)}
        self.patch_index = {key: p for p, key in enumerate(keys)}
        self.R = torch.as_tensor(window.R_wb, dtype=torch.float64)
        self.t = torch.as_tensor(window.t_wb, dtype=torch.float64)
        self.K = torch.as_tensor(window.intrinsics, dtype=torch.float64)
        self.T_bc = torch.as_tensor(window.T_bc, dtype=torch.float64)
        self.inv_depth = np.asarray(window.inv_depth, dtype=np.float64)

    @classmethod
    def from_recorder(cls, recorder: WindowRecorder, config: SmootherConfig | None = None
                      ) -> tuple[SmoothingTeacher, SmoothResult]:
        """Smooth the recorded pass and teach from its solution."""
        window, ids, keys = recorder.batch_window()
        res = smooth_batch(window, recorder.solve, config)
        return cls(res.window, ids, keys), res

    def __len__(self) -> int:
        return len(self.frame_index)

    def frames(self, frame_ids: np.ndarray | list[int]) -> np.ndarray:
        """The teacher's index of each frame id (-1: the teacher has no such frame)."""
        return np.array([self.frame_index.get(int(f), -1) for f in frame_ids], dtype=np.int64)

    def targets(self, patch_frame: np.ndarray, patch_uv: np.ndarray, inv_depth: np.ndarray,
                edge_patch: np.ndarray, edge_dst: np.ndarray,
                observed_uv: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Targets (E,2) of edges (patch index (E,), destination frame id (E,)) of patches
        with source frame ids (P,), centres (P,2) and inverse depths (P,), and which of them
        the teacher gives (E,): both frames smoothed, in front of the camera. A patch the pass
        recorded takes the smoothed inverse depth; any other, with ``observed_uv`` (E,2, its
        matches), its inverse depth fitted to them under the smoothed poses (else
        ``inv_depth`` as given)."""
        patch_frame = np.asarray(patch_frame, dtype=np.int64)
        edge_patch = np.asarray(edge_patch, dtype=np.int64)
        src_k = self.frames(patch_frame)[edge_patch]
        dst_k = self.frames(edge_dst)
        ok_frames = (src_k >= 0) & (dst_k >= 0)
        d = np.asarray(inv_depth, dtype=np.float64).copy()
        known = np.array([self.patch_index.get(k, -1)
                          for k in patch_keys(patch_frame, patch_uv)], dtype=np.int64)
        d[known >= 0] = self.inv_depth[known[known >= 0]]
        uv_src = torch.as_tensor(np.asarray(patch_uv, dtype=np.float64))
        if observed_uv is not None and bool((known < 0).any()):
            fit = ok_frames & (known[edge_patch] < 0)
            d = self._fit_depths(d, uv_src, edge_patch[fit], src_k[fit], dst_k[fit],
                                 torch.as_tensor(np.asarray(observed_uv, np.float64)[fit]))
        e = torch.as_tensor(edge_patch)
        s = torch.as_tensor(np.where(ok_frames, src_k, 0))
        j = torch.as_tensor(np.where(ok_frames, dst_k, 0))
        uv, front = reproject(self.R, self.t, self.T_bc, self.K, uv_src[e],
                              torch.as_tensor(d)[e].clamp_min(1e-6), s, j)
        ok = torch.as_tensor(ok_frames) & front & torch.isfinite(uv).all(-1)
        return uv, ok

    def _fit_depths(self, d: np.ndarray, uv_src: torch.Tensor, edge_patch: np.ndarray,
                    src: np.ndarray, dst: np.ndarray, observed: torch.Tensor,
                    iters: int = 3) -> np.ndarray:
        """Gauss-Newton on each patch's inverse depth alone (poses: the smoothed ones)."""
        if edge_patch.size == 0:
            return d
        e, s, j = (torch.as_tensor(a) for a in (edge_patch, src, dst))
        dd = torch.as_tensor(d)
        for _ in range(iters):
            eps = 1e-4 * (dd.abs() + 1e-3)
            uv0, _ = reproject(self.R, self.t, self.T_bc, self.K, uv_src[e], dd[e], s, j)
            uv1, _ = reproject(self.R, self.t, self.T_bc, self.K, uv_src[e], (dd + eps)[e], s, j)
            J = (uv1 - uv0) / eps[e, None]
            r = uv0 - observed
            good = torch.isfinite(J).all(-1) & torch.isfinite(r).all(-1)
            num = torch.zeros_like(dd).index_add_(0, e[good], (J * r).sum(-1)[good])
            den = torch.zeros_like(dd).index_add_(0, e[good], (J * J).sum(-1)[good])
            step = torch.where(den > 0, num / den.clamp_min(1e-12), torch.zeros_like(dd))
            dd = (dd - step).clamp(MIN_INV_DEPTH, MAX_INV_DEPTH)
        return dd.numpy()

    def interval_states(self, frame_ids: list[int]
                        ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """The smoothed (R_i, p_i, v_i, R_j, p_j, v_j) of the intervals between consecutive
        ``frame_ids`` (K-1 each) and which of them the teacher has (both ends smoothed)."""
        k = self.frames(frame_ids)
        ok = (k[:-1] >= 0) & (k[1:] >= 0)
        a, b = np.where(k[:-1] >= 0, k[:-1], 0), np.where(k[1:] >= 0, k[1:], 0)
        w = self.window
        return (w.R_wb[a], w.t_wb[a], w.v_w[a], w.R_wb[b], w.t_wb[b], w.v_w[b]), ok
