"""Monocular visual odometry: front end (learned or KLT) + the torch visual-only window solver.

Per frame (DPVO's loop, stateless predictor): predict the new pose with a damped
constant-velocity model, add patches with the recent median inverse depth, link every patch to
every other window frame, then ``updates`` times: reproject -> front end -> 2 Gauss-Newton
iterations. Initialisation waits for motion (new frames are dropped while the median flow from the
oldest frame stays below ``init_motion_frac`` of the width); then the first ``init_frames`` frames
are solved together ``init_updates`` times with only the first pose fixed and the scale
normalised (median inverse depth 1); afterwards the two
oldest window frames are fixed (gauge and monocular scale). Keyframing as DPVO: the frame two
before the newest is dropped when the motion between its neighbours is small; with
``max_keyframe_gap`` set, never so that more than that many frames separate two keyframes (the
IMU constraint of docs/conventions.md; visual-only tracking leaves it unbounded, because keyframes
forced while the camera stands still leave the window without baseline and the scale drifts).
The trajectory is scale-free: evaluate it with Sim(3) alignment.
"""

from __future__ import annotations

import dataclasses
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from avio.backend.torch_ba import visual_gauss_newton
from avio.errors import ArgumentError, ConfigError
from avio.frontend.edges import EdgeSet, Frontend, PatchSet
from avio.geometry import se3
from avio.vio.patch_graph import Edges, PatchGraph
from avio.vio.pose_history import PoseHistory

if TYPE_CHECKING:
    from avio.learning.online import OnlineLearner


@dataclass(frozen=True)
class VoConfig:
    """Tracking parameters (defaults sized for the ``cpu`` preset on 2 cores)."""

    window: int = 10  # frames in the window (keyframes + the newest two)
    fixed_frames: int = 2  # oldest window frames held fixed after initialisation (gauge, scale)
    patches_per_frame: int = 48
    updates: int = 1  # front end + solver rounds per frame after initialisation (2: ~1.6x slower)
    ba_iters: int = 2  # Gauss-Newton iterations per round (the paper's two)
    init_frames: int = 6
    init_updates: int = 8
    init_motion_frac: float = 0.003  # of the width: median flow needed before initialising
    keyframe_flow_frac: float = 0.02  # of the image width: below this motion, drop the frame
    max_keyframe_gap: int | None = None  # VIO: 3 (docs/conventions.md); visual only: unbounded
    motion_damping: float = 0.5
    damping: float = 1e-4
    edge_margin_px: float = 8.0
    # edge budget: a patch links only to window frames at most this many positions from its
    # own (the paper's local edges); None links every patch to every window frame
    edge_frame_radius: int | None = None
    # fewer edges: beyond this many positions a patch links only to every other window frame
    # (gaps near+2, near+4, ...); None links to all of them
    edge_thin_beyond: int | None = None
    # solver weight = front-end confidence ** this (0: ignore it); None: the front end's own
    confidence_power: float | None = None
    robust: bool = True  # Huber-reweight the front end's corrections (IRLS)
    robust_min_frac: float = 0.004  # Huber threshold floor, fraction of the image width
    robust_mad_factor: float = 3.0  # Huber threshold = this x the robust spread of the flows
    min_inv_depth: float = 1e-3
    max_inv_depth: float = 50.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.window < 4:
            raise ConfigError(f"window must hold at least 4 frames, got {self.window}")
        if not 2 <= self.fixed_frames < self.window - 2:
            raise ConfigError(f"fixed_frames must lie in [2, window - 3], got {self.fixed_frames}")
        if not 2 <= self.init_frames <= self.window:
            raise ConfigError(f"init_frames must lie in [2, window], got {self.init_frames}")
        if (self.max_keyframe_gap is not None and self.max_keyframe_gap < 2) or min(
                self.patches_per_frame, self.updates) < 1:
            raise ConfigError("max_keyframe_gap must be >= 2 (or None), patches_per_frame and "
                              "updates >= 1")
        for name in ("edge_frame_radius", "edge_thin_beyond"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"{name} must be >= 1 (or None), got {value}")
        if self.confidence_power is not None and not self.confidence_power >= 0:
            raise ConfigError(f"confidence_power must be >= 0 (0: ignore the front end's "
                              f"confidence), got {self.confidence_power}")


@dataclass
class StepTimes:
    """Accumulated wall time per stage (seconds) and counts."""

    seconds: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    frames: int = 0
    edges: int = 0
    rounds: int = 0

    def add(self, stage: str, t0: float) -> float:
        now = time.perf_counter()
        self.seconds[stage] += now - t0
        return now

    def summary(self) -> dict:
        """Milliseconds per frame for each stage, and totals."""
        n = max(self.frames, 1)
        out = {f"{k}_ms_per_frame": 1000 * v / n for k, v in self.seconds.items()}
        total = sum(self.seconds.values())
        out.update(frames=self.frames, total_s=total, fps=self.frames / total if total else None,
                   mean_edges_per_round=self.edges / max(self.rounds, 1))
        return out


@dataclass
class EdgeLog:
    """Matches the solver used in the last round of every ``every``-th tracked frame: the
    tracked frame's id, source frame id and pixel, target frame id and pixel, the start the
    match was predicted from (the reprojection through the estimate), mean confidence.
    Edges into the tracked frame itself are its fresh matches; the others have been refined
    over earlier frames' rounds."""

    every: int = 4
    at_id: list[np.ndarray] = field(default_factory=list)
    src_id: list[np.ndarray] = field(default_factory=list)
    src_uv: list[np.ndarray] = field(default_factory=list)
    dst_id: list[np.ndarray] = field(default_factory=list)
    dst_uv: list[np.ndarray] = field(default_factory=list)
    start_uv: list[np.ndarray] = field(default_factory=list)
    confidence: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything recorded, concatenated (empty arrays when nothing was)."""
        shapes = {"src_uv": (0, 2), "dst_uv": (0, 2), "start_uv": (0, 2)}
        return {f.name: np.concatenate(v) if (v := getattr(self, f.name))
                else np.zeros(shapes.get(f.name, (0,)))
                for f in dataclasses.fields(self) if f.name != "every"}


@dataclass
class LearningMatch:
    """One round's matches with gradients into the front end, kept for the learner until the
    round's solve: what :meth:`OnlineLearner.visual_feedback` scores."""

    target: torch.Tensor  # (E,2) float64 targets
    weight: torch.Tensor  # (E,2) the solver's weights, confidence ** power x robust weight
    confidence: torch.Tensor  # (E,2) the predictor's confidences (confidence_target)
    jittered: torch.Tensor | None  # the same edges from jittered starts (start_jitter_px)
    conf_drift: torch.Tensor | None  # the confidence anchor's term (confidence_anchor)


class VisualOdometry:
    """Feeds undistorted frames through a :class:`Frontend` and the visual window solver.

    With ``record_edges`` the matches the solver used in the last round of every 4th tracked
    frame are kept in :attr:`edge_log` (for checks against ground-truth poses, e.g. epipolar
    errors). With a ``learning`` (:class:`~avio.learning.online.OnlineLearner`) attached, the
    solution of every round feeds its losses back while its modules are started."""

    def __init__(self, frontend: Frontend, intrinsics: np.ndarray, T_bc: np.ndarray,
                 image_size: tuple[int, int], config: VoConfig | None = None,
                 record_edges: bool = False, learning: OnlineLearner | None = None) -> None:
        self.frontend = frontend
        self.cfg = config or VoConfig()
        self.K = torch.as_tensor(np.asarray(intrinsics, dtype=np.float64))
        self.T_bc = torch.as_tensor(np.asarray(T_bc, dtype=np.float64))
        self.size = (int(image_size[0]), int(image_size[1]))
        self.graph = PatchGraph()
        self.history = PoseHistory()
        self.gen = torch.Generator().manual_seed(self.cfg.seed)
        self.initialized = False
        self.times = StepTimes()
        self.edge_log: EdgeLog | None = EdgeLog() if record_edges else None
        self.confidence_power = (self.cfg.confidence_power if self.cfg.confidence_power is not None
                                 else frontend.confidence_power)
        self.learning = learning
        # this round's matches with gradients into the front end (learning), else None
        self._grad: LearningMatch | None = None
        # Listeners (they read, never change the tracker): the last round's matches (viewers),
        # and functions called with the tracker while its oldest keyframe, index 0 of the
        # graph, leaves the window (the map, vio.keyframe_map).
        self.last_prediction: EdgeSet | None = None
        self.last_image: tuple[int, np.ndarray] | None = None  # (frame id, undistorted grey)
        self.retire_listeners: list[Callable[[VisualOdometry], None]] = []

    # ----------------------------------------------------------------------------- tracking
    def track(self, frame_id: int, t_ns: int, image: np.ndarray) -> None:
        """Process one undistorted grey frame (H,W) uint8 at the calibrated size.

        ``frame_id`` is the frame's index in its sequence (increasing; the keyframe gap is
        counted in id differences)."""
        h, w = image.shape[:2]
        if (w, h) != self.size:
            raise ArgumentError(f"frame {frame_id}: size {(w, h)} differs from the calibration "
                             f"{self.size}")
        t0 = time.perf_counter()
        self._add_image(frame_id, image)
        t0 = self.times.add("encode", t0)
        R, t = self._predict_pose()
        self.graph.add_frame(frame_id, t_ns, R, t)
        uv = self.frontend.select_patches(frame_id, self.cfg.patches_per_frame, self.gen)
        d = torch.full((uv.shape[0],), self._recent_inv_depth(), dtype=torch.float64)
        self.graph.add_patches(frame_id, uv.double(), d)
        t0 = self.times.add("patches", t0)
        if not self.initialized:
            if len(self.graph) >= self.cfg.init_frames and not self._moved():
                self._drop_newest_while_static()
            elif len(self.graph) >= self.cfg.init_frames:
                for _ in range(self.cfg.init_updates):
                    self._round(n_fixed=1)
                    self._normalize_scale()
                self.initialized = True
        else:
            for _ in range(self.cfg.updates):
                last = self._round(n_fixed=self.cfg.fixed_frames)
            if (self.edge_log is not None and last is not None
                    and frame_id % self.edge_log.every == 0):
                self._log_edges(frame_id, *last)
            self._keyframe_step()
        t0 = time.perf_counter()
        while len(self.graph) > self.cfg.window:
            self._retire_oldest()
        self._keep_learning_images()
        self.times.add("bookkeeping", t0)
        self.times.frames += 1

    def _add_image(self, frame_id: int, image: np.ndarray) -> None:
        """The frame's features for the front end, and its intensities for the learner."""
        self.last_image = (frame_id, image)
        self.frontend.add_frame(frame_id, image)
        if self.learning is not None:
            self.learning.add_image(frame_id, image)

    def _keep_learning_images(self) -> None:
        if self.learning is not None:
            self.learning.keep_images(self.graph.frame_ids)

    def _moved(self) -> bool:
        """Motion probe before initialisation (DPVO): the median flow of the oldest frame's
        patches into the newest frame, as matched by the front end from where they were."""
        g = self.graph
        patch = g.patches_of([g.frame_ids[0]])
        if patch.numel() == 0:
            return True
        t0 = time.perf_counter()
        dst = torch.full_like(patch, g.frame_ids[-1])
        pred = self.frontend.predict(PatchSet(g.patch_frame, g.patch_uv, g.inv_depth), patch,
                                     dst, g.patch_uv[patch])
        self.times.add("frontend", t0)
        ok = pred.confidence.mean(-1) > 0.1
        if not bool(ok.any()):
            return False
        flow = (pred.target_uv.double() - g.patch_uv[patch])[ok].norm(dim=-1)
        return float(flow.median()) >= self.cfg.init_motion_frac * self.size[0]

    def _drop_newest_while_static(self) -> None:
        """Before initialisation and without motion (as DPVO): the new frame takes the pose of
        the previous one (identity relative pose) and leaves, so initialisation waits for
        parallax against the first frames."""
        g = self.graph
        fid, prev = g.frame_ids[-1], g.frame_ids[-2]
        self.history.set_relative(fid, g.t_ns[-1], prev, g.R[-2], g.t[-2], g.R[-2], g.t[-2])
        g.remove_frame(fid)
        self.frontend.remove_frame(fid)

    def _predict_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Damped constant velocity in the body frame; identity before two frames exist."""
        g = self.graph
        if len(g) == 0:
            return torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
        if len(g) == 1 or not self.initialized:
            return g.R[-1].clone(), g.t[-1].clone()
        dR, dt = se3.between(g.R[-2], g.t[-2], g.R[-1], g.t[-1])
        xi = self.cfg.motion_damping * se3.logmap(dR, dt)
        mR, mt = se3.expmap(xi)
        return se3.compose(g.R[-1], g.t[-1], mR, mt)

    def _recent_inv_depth(self) -> float:
        """Median inverse depth of the last three frames' patches (1 before any)."""
        g = self.graph
        if g.n_patches == 0:
            return 1.0
        recent = g.patches_of(g.frame_ids[-4:-1]) if len(g) > 1 else torch.arange(g.n_patches)
        if recent.numel() == 0:
            recent = torch.arange(g.n_patches)
        return float(g.inv_depth[recent].median())

    def _round(self, n_fixed: int) -> tuple[Edges, EdgeSet] | None:
        """One front-end call on all edges, then ``ba_iters`` Gauss-Newton iterations; returns
        the edges and the front end's prediction (None without edges)."""
        g, cfg = self.graph, self.cfg
        matched = self._match()
        if matched is None:
            return None
        edges, pred, weight = matched
        t0 = time.perf_counter()
        m = self._grad
        target, w = (pred.target_uv.double(), weight) if m is None else (m.target, m.weight)
        R, t, d = visual_gauss_newton(
            g.R, g.t, g.inv_depth, g.patch_uv, g.patch_local_frame(), edges.patch,
            edges.dst_local, target, w, self.K,
            self.T_bc, n_fixed=min(n_fixed, len(g) - 1), iters=cfg.ba_iters,
            damping=cfg.damping, image_size=self.size)
        if m is not None:  # the solve itself is the differentiable replica
            t0 = self.times.add("solver", t0)
            self.learning.visual_feedback(g.frame_ids, R, t, d, g.patch_uv,
                                          g.patch_local_frame(), edges.patch, edges.dst_local,
                                          self.K, self.T_bc, target, m.jittered,
                                          m.conf_drift, w, m.confidence)
            t0 = self.times.add("learning", t0)
            R, t, d = R.detach(), t.detach(), d.detach()
        ok = torch.isfinite(R).all() and torch.isfinite(t).all() and torch.isfinite(d).all()
        if ok:
            g.R, g.t = R, t
            g.inv_depth = d.clamp(cfg.min_inv_depth, cfg.max_inv_depth)
        self.times.add("solver", t0)
        self.times.edges += len(edges)
        self.times.rounds += 1
        return edges, pred

    def _match(self) -> tuple[Edges, EdgeSet, torch.Tensor] | None:
        """Edges of the window, the front end's prediction on them and the solver weights
        (confidence ** power, Huber-reweighted); None without edges."""
        g, cfg = self.graph, self.cfg
        self._grad = None
        t0 = time.perf_counter()
        edges = g.edges(self.K, self.T_bc, self.size, cfg.edge_margin_px, cfg.edge_frame_radius,
                        cfg.edge_thin_beyond)
        t0 = self.times.add("edges", t0)
        if len(edges) == 0:
            return None
        patches = PatchSet(g.patch_frame, g.patch_uv, g.inv_depth)
        if self._learns_visual():
            pred, target, conf, anchor_conf = self.frontend.predict_differentiable(
                patches, edges.patch, edges.dst_id, edges.init_uv, self.learning.anchor,
                conf_head_only=self.learning.cfg.confidence_anchor_reach == "head")
            offsets = self.learning.start_offsets(len(edges))
            jittered = None if offsets is None else self.frontend.predict_jittered(
                patches, edges.patch, edges.dst_id, edges.init_uv, offsets).double()
            drift = (None if anchor_conf is None
                     else self.learning.confidence_drift(conf, anchor_conf))
        else:
            pred = self.frontend.predict(patches, edges.patch, edges.dst_id, edges.init_uv)
        self.times.add("frontend", t0)
        self.last_prediction = pred
        robust = (self._robust_weight(pred.target_uv.double() - edges.init_uv)[:, None]
                  if cfg.robust else 1.0)
        weight = pred.confidence.double() ** self.confidence_power * robust
        if self._learns_visual():
            self._grad = LearningMatch(target.double(),
                                       conf.double() ** self.confidence_power * robust, conf,
                                       jittered, drift)
        return edges, pred, weight

    def _learns_visual(self) -> bool:
        """Whether this round's matches must carry gradients (visual learning started)."""
        return (self.learning is not None and self.learning.learns("visual")
                and hasattr(self.frontend, "predict_differentiable"))

    def _log_edges(self, frame_id: int, edges: Edges, pred: EdgeSet) -> None:
        """Append the round's edges (int32 ids, float32 values) to :attr:`edge_log`."""
        log, patch = self.edge_log, edges.patch
        log.at_id.append(np.full(len(edges), frame_id, dtype=np.int32))
        log.src_id.append(self.graph.patch_frame[patch].int().numpy())
        log.src_uv.append(self.graph.patch_uv[patch].float().numpy())
        log.dst_id.append(edges.dst_id.int().numpy())
        log.dst_uv.append(pred.target_uv.float().numpy())
        log.start_uv.append(pred.init_uv.float().numpy())
        log.confidence.append(pred.confidence.float().mean(-1).numpy())

    def _robust_weight(self, flow: torch.Tensor) -> torch.Tensor:
        """Huber weights (E,) of the proposed corrections: the threshold follows the bulk of the
        flows (MAD scale) with a floor, so mismatches far from the consensus lose influence
        while the initial, legitimately large corrections keep theirs."""
        r = flow.norm(dim=-1)
        spread = 1.4826 * float(r.median()) if r.numel() else 0.0
        k = max(self.cfg.robust_min_frac * self.size[0], self.cfg.robust_mad_factor * spread)
        return torch.clamp(k / r.clamp_min(1e-12), max=1.0)

    def _normalize_scale(self) -> None:
        """Fix the monocular scale during initialisation: median inverse depth 1, frame 0 kept."""
        g = self.graph
        s = float(g.inv_depth.median())
        if s > 0 and np.isfinite(s):
            t_ref = g.t[0].clone()
            g.t = (g.t - t_ref) * s + t_ref
            g.inv_depth = g.inv_depth / s

    def _keyframe_step(self) -> None:
        """Drop the frame two before the newest when its neighbours barely moved apart."""
        g = self.graph
        k = len(g) - 3
        if k < 2:
            return
        ts = g.frame_ids
        gap = self.cfg.max_keyframe_gap
        if gap is not None and ts[k + 1] - ts[k - 1] > gap:
            return
        flow = 0.5 * (g.mean_flow(k - 1, k + 1, self.K, self.T_bc)
                      + g.mean_flow(k + 1, k - 1, self.K, self.T_bc))
        if flow < self.cfg.keyframe_flow_frac * self.size[0]:
            fid = ts[k]
            self.history.set_relative(fid, g.t_ns[k], ts[k - 1], g.R[k - 1], g.t[k - 1],
                                      g.R[k], g.t[k])
            g.remove_frame(fid)
            self.frontend.remove_frame(fid)

    def _retire_oldest(self) -> None:
        g = self.graph
        for listener in self.retire_listeners:
            listener(self)
        fid = g.frame_ids[0]
        self.history.set_absolute(fid, g.t_ns[0], g.R[0], g.t[0])
        g.remove_frame(fid)
        self.frontend.remove_frame(fid)

    # ------------------------------------------------------------------------------ output
    def trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns, p_wb, R_wb) of every frame seen so far (the window's current estimates)."""
        g = self.graph
        return self.history.trajectory(g.pose_map(), dict(zip(g.frame_ids, g.t_ns, strict=True)))
