"""Monocular visual-inertial odometry: the paper's tracking loop (Sec. 3.1, 3.3, Fig. 2).

Per frame, once initialised: the bias of the new IMU interval is predicted (the bias GRU from
the interval's samples and the previous VIBA bias, or the VIBA bias itself in random-walk mode),
the new state is propagated by the IMU at that bias, patches and edges are added, the front end
predicts the matches once, and the 10-keyframe window is solved by two Gauss-Newton iterations
of visual-inertial bundle adjustment (GTSAM, or the torch replica: the same window, the same
factors). Keyframes are culled as DPVO culls them but never more than ``max_keyframe_gap``
frames apart; the IMU interval across a culled frame is re-cut from the raw samples. When the
oldest keyframe leaves, it is marginalised into a prior on the remaining keyframes
(``window_prior``; see :class:`VioConfig`).

Initialisation (:meth:`VisualInertialOdometry.track` before ``initialised``):
- *static*: the first ``static_window_s`` of IMU are still -> gravity direction and gyro bias
  from the IMU, zero velocity; metric scale comes from the IMU once the camera moves;
- *dynamic*: otherwise the visual-only bootstrap (``VisualOdometry``) runs until it has tracked
  ``init_window_s`` seconds; then visual-inertial alignment (gyro bias, velocities, gravity,
  scale) gives a gravity-aligned metric map; refused alignments are logged and retried.
Frames before initialisation keep their bootstrap poses mapped into the metric world, so the
trajectory covers the whole sequence.

Standing still (still IMU and near-zero image motion) puts a zero-velocity prior on the frame.
Losing track (too few edges, a non-finite or exploding solve) restarts the window from the
newest IMU-propagated state; the count is reported.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from avio.backend.gtsam_window import solve_window
from avio.backend.marginalization import drop_prior_frame, marginalize_oldest
from avio.backend.problem import SolveConfig
from avio.backend.torch_ba import TorchWindow, window_gauss_newton
from avio.backend.window import ImuConfig, MarginalPrior, Window
from avio.data.types import ImuNoise, ImuSamples
from avio.devices import resolve_device
from avio.errors import AvioError, ConfigError, DataError, ImageError
from avio.frontend.edges import Frontend
from avio.geometry.projection import reproject
from avio.imu.propagation import propagate
from avio.learning.bias_net import BiasNet
from avio.vio.alignment import AlignmentResult, align_visual_inertial, spaced_frames
from avio.vio.imu_buffer import ImuBuffer, padded_intervals
from avio.vio.init_smoothing import smooth_before_anchor
from avio.vio.patch_graph import Edges
from avio.vio.pose_history import PoseHistory
from avio.vio.static_init import StaticInit, is_still, static_initialize
from avio.vio.visual_odometry import VisualOdometry, VoConfig

if TYPE_CHECKING:
    from avio.learning.online import OnlineLearner

log = logging.getLogger(__name__)

BACKENDS = ("gtsam", "torch")
BIAS_MODELS = ("learned", "random-walk")


# (interval samples, previous VIBA accel and gyro bias) -> the interval's (accel, gyro) bias
BiasSource = Callable[[ImuSamples, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _read(image: np.ndarray | Callable[[], np.ndarray]) -> np.ndarray:
    """The image itself, or what its reader returns (a tracker reads only frames it tracks)."""
    return image() if callable(image) else image


# A negative alignment scale this many of its standard deviations below zero counts as a
# bootstrap moving against the IMU (one-sided, about 2 % by chance per attempt).
WRONG_SIGN_SIGMAS = 2.0


@dataclass(frozen=True)
class VioConfig:
    """Visual-inertial tracking parameters; ``tracking`` holds the visual ones (patches,
    front-end weighting, the bootstrap's visual-only solver)."""

    tracking: VoConfig = field(default_factory=lambda: VoConfig(max_keyframe_gap=3))
    backend: str = "gtsam"
    imu_bias: str = "learned"
    ba_iters: int = 2  # Gauss-Newton iterations of VIBA per frame (the paper's two)
    init_ba_iters: int = 6  # the full VIBA right after initialisation
    damping: float = 1e-4
    # dynamic initialisation
    init_window_s: float = 1.5  # bootstrap seconds before the first alignment
    init_retry_s: float = 0.25
    init_max_window_s: float = 3.0  # the alignment uses at most the last this many seconds
    init_min_scale: float = 1e-3
    init_max_gravity_error: float = 0.1  # relative |g| error of the unconstrained solve
    init_max_residual: float = 0.1  # m/s, RMS of the alignment's velocity equations
    init_max_scale_std: float = 0.2  # relative std of the aligned scale (VIBA refines it)
    # The alignment takes bootstrap frames at least this far apart (the newest always), the
    # IMU preintegrated across the frames between. Scale multiplies the visual displacements,
    # which carry the bootstrap's noise: over 50 ms steps that noise biases the least-squares
    # scale towards zero (ground-truth poses with 3 mm of noise, a 3-s moving start: 0.13x the
    # true scale every frame, 0.97-1.02x at 0.25-0.3 s; docs/initialisation.md). 0: every frame.
    init_align_spacing_s: float = 0.25
    # Restart the visual bootstrap after this many alignments in a row found its translation
    # opposite to the IMU's (a linear scale below zero by WRONG_SIGN_SIGMAS of its standard
    # deviations): a mirrored or diverged bootstrap does not recover by waiting. 0: never.
    init_restart_after: int = 2
    # After a dynamic initialisation, the frames that already left the window are smoothed
    # once with the IMU, anchored at the oldest keyframe's solved state (vio.init_smoothing);
    # False keeps the bootstrap's aligned poses for them.
    init_smoothing: bool = True
    # ... and once more when that anchor keyframe is marginalised, from its final solved state
    # (the same inputs, an anchor refined by every later keyframe of its window). Measured
    # 2026-12-25: eight moving starts never tuned on 0.985x (geometric mean of the median
    # ATE ratios, seeds 0-2), MH_01 5.19 -> 5.17 mm (median, seeds 0-4); docs/initialisation.md
    init_resmoothing: bool = True
    # static initialisation
    static_window_s: float = 1.0
    # standing still
    still_window_s: float = 0.5  # IMU seconds judged for stillness (>= 8 blocks of 50 ms)
    still_flow_px: float = 1.0  # median image motion across the window below this: at rest
    zero_velocity_sigma: float = 0.01  # m/s
    # when a frame after a still one is not still: the window frames of the last this many
    # seconds lose their still flags (the stillness tests lag a gentle start); 0: off
    still_release_s: float = 0.0
    # gauge of a fresh window (no marginalisation prior yet)
    first_rot_sigma: float = 1e-3  # with first_tilt_sigma set: the yaw (about world z) only
    first_tilt_sigma: float | None = None  # roll and pitch; None: first_rot_sigma
    first_trans_sigma: float = 1e-3
    first_vel_sigma: float = 0.1
    # Roll and pitch of the first keyframe after a static initialisation (rad; None:
    # first_tilt_sigma as after a dynamic one). At rest the accelerometer bias across gravity
    # is indistinguishable from a tilt: the static initialisation puts all of it into the tilt,
    # and a 1e-3 rad prior then holds that tilt, and the bias that cancels it, until
    # marginalisation forgets them. 0.02 rad is a 0.2 m/s^2 horizontal bias, so the window
    # can trade the two once the body turns.
    static_tilt_sigma: float | None = 0.02
    # What holds the window when its oldest keyframe leaves. "marginal" (default, as VINS-Mono):
    # the oldest keyframe's state and its patches' depths are marginalised with every factor
    # touching them (its patches' reprojections, its IMU factor, bias prior, the previous
    # prior) into a dense prior on the remaining keyframes; a culled keyframe is marginalised
    # out of that prior. The gauge priors (first_*_sigma) then act once, at initialisation.
    # "anchor": priors on the new oldest keyframe at its current estimate, as DPVO fixes its
    # oldest poses. The anchor forgets: it holds the initial tilt and re-estimates the biases
    # from each 1.5 s window (default sequence, exact matches: 0.088 m against 0.029 m).
    window_prior: str = "marginal"
    # losing track
    min_edges: int = 40
    max_median_residual_frac: float = 0.05  # of the image width, after the solve
    max_speed: float = 20.0  # m/s: faster is a diverged solve
    # learned-bias prior (paper Eq. 11-12). With the bias chain (below) it is loose: the chain
    # carries the bias from keyframe to keyframe and the prior adds the GRU's prediction. The
    # paper's model alone (no chain, 0.02 / 0.002) is 1.2-5x worse than random walk with an
    # untrained GRU on every synthetic sequence (docs/online_learning.md, "Bias chain").
    bias_prior_sigma_acc: float = 0.1
    bias_prior_sigma_gyro: float = 0.01
    # The GRU's previous-bias input: "window_mean" (default) averages the VIBA biases of the
    # window's keyframes; "previous" takes the newest one's, a single-interval estimate whose
    # noise the untrained GRU passes on (default sequence: 0.061 m against 0.041 m).
    bias_input: str = "window_mean"
    # learned bias: also the random walk's between-bias factors (SolveConfig.bias_chain)
    bias_chain: bool = True
    # Frames that barely moved (real time on a CPU). After initialisation, a frame into which
    # the newest keyframe's patches move by less than skip_flow_frac of the image width (mean,
    # at the IMU-predicted pose) is not tracked: no encoder, front end or solve. Its pose is
    # that prediction, kept relative to the newest keyframe (so it follows that keyframe's later
    # corrections); its IMU joins the next frame's interval. At most max_skipped_run frames
    # since the newest keyframe (2: the window sees at least every third frame; frame ids
    # count frames; at most 1 after a keyframe flagged still). skip_flow_frac 0 tracks every
    # frame (configs/run/every_frame.yaml). Two skips rather than one: on the twelve held-out
    # synthetic rows a geometric mean of the ATE ratios of 0.85. 3 % of the width rather than
    # 2 %: ~10 % fewer frames tracked on MH_01 (and 0.0083 against 0.0109 m over five seeds),
    # a geometric mean of 0.99 over eighteen synthetic rows (docs/speed.md, eighth round).
    skip_flow_frac: float = 0.03
    max_skipped_run: int = 2
    # The IMU model against the sensor.yaml's (issue 41): factors on its white-noise densities
    # (accelerometer and gyroscope) and on its bias random walks, as classic systems inflate
    # them; and the gravity magnitude (None: ImuNoise's, 9.81). 1.0 / None: the file as it is.
    # White noise x2 by default (a MAV's vibration is not in a datasheet density): with the
    # centered hold below, MH_01's real IMU 6.1 -> 5.4 mm (five seeds, every seed better or
    # equal), the held-out synthetic rows 0.91 of the forward-hold baseline (docs/real_imu.md);
    # x5 diverges on two MH_01 seeds.
    imu_noise_scale: float = 2.0
    imu_walk_scale: float = 1.0
    gravity: float | None = None
    # Camera-IMU time offset, seconds: an image stamped t_cam was taken at IMU time
    # t_cam + image_time_offset_s (OpenVINS's t_imu = t_cam + t_d, here fixed). The stream
    # shifts every image's time by it; the trajectory's times are then the IMU clock's.
    image_time_offset_s: float = 0.0
    # The preintegration holds sample k over [t_k, t_k+1) (forward zero-order hold), which lags
    # the integrated motion by half a sample period (2.5 ms at 200 Hz). True: the stream
    # (avio.vio.stream, every runner's entry) moves each IMU time back by half the period of
    # ImuNoise.rate_hz, so that a sample is held over the step it is the middle of (a midpoint
    # rule); image and trajectory times are unchanged. MH_01 real IMU, seeds 0-4: median SE(3)
    # ATE 0.0061 m against 0.0067 m (every seed better); seven held-out synthetic rows, seeds
    # 0-2: geometric mean of the median ratios 0.90 (docs/real_imu.md). Alone it let the V1_01
    # static excerpt drift 2.1 cm on seed 0 (floor 2 cm); with the white noise x2 above the
    # drift is 1.1-1.8 cm over seeds 0-4 (forward hold: 1.0-1.35 cm). False: the forward hold.
    imu_centered_hold: bool = True

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.window_prior not in ("anchor", "marginal"):
            raise ConfigError(f"window_prior must be 'anchor' or 'marginal', got "
                              f"{self.window_prior!r}")
        if self.bias_input not in ("window_mean", "previous"):
            raise ConfigError(f"bias_input must be 'window_mean' or 'previous', got "
                              f"{self.bias_input!r}")
        if self.imu_bias not in BIAS_MODELS:
            raise ConfigError(f"imu_bias must be one of {BIAS_MODELS}, got {self.imu_bias!r}")
        gap = self.tracking.max_keyframe_gap
        if gap is None or gap < 2:
            raise ConfigError("VIO needs tracking.max_keyframe_gap >= 2 (the paper's 3)")
        if self.ba_iters < 1 or self.init_ba_iters < 1 or self.min_edges < 1:
            raise ConfigError("ba_iters, init_ba_iters and min_edges must be >= 1")
        for name in ("init_window_s", "init_retry_s", "init_max_window_s", "static_window_s",
                     "still_window_s", "zero_velocity_sigma", "first_rot_sigma",
                     "first_trans_sigma", "first_vel_sigma", "bias_prior_sigma_acc",
                     "bias_prior_sigma_gyro", "max_speed", "max_median_residual_frac",
                     "init_max_scale_std", "init_max_residual"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("first_tilt_sigma", "static_tilt_sigma"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0 (or None), got {getattr(self, name)}")
        if self.init_max_window_s < self.init_window_s:
            raise ConfigError("init_max_window_s must be >= init_window_s")
        for name in ("init_align_spacing_s", "still_release_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (isinstance(self.init_restart_after, int) and self.init_restart_after >= 0):
            raise ConfigError(f"init_restart_after must be an integer >= 0, got "
                              f"{self.init_restart_after!r}")
        if not (self.skip_flow_frac >= 0 and self.max_skipped_run >= 0):
            raise ConfigError("skip_flow_frac and max_skipped_run must be >= 0")
        for name in ("imu_noise_scale", "imu_walk_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be finite and > 0, got {value}")
        if self.gravity is not None and not (np.isfinite(self.gravity) and self.gravity > 0):
            raise ConfigError(f"gravity must be finite and > 0 (or None), got {self.gravity}")
        if not (np.isfinite(self.image_time_offset_s) and abs(self.image_time_offset_s) < 1.0):
            raise ConfigError("image_time_offset_s must be finite and under 1 s in magnitude, "
                              f"got {self.image_time_offset_s}")

    @property
    def solve_mode(self) -> str:
        """The backend's solve mode of ``imu_bias``."""
        return "learned" if self.imu_bias == "learned" else "random_walk"

    def imu_noise(self, noise: ImuNoise) -> ImuNoise:
        """``noise`` (the sensor.yaml's) with this config's scale factors and gravity applied;
        ``noise`` itself when they are all 1 / None."""
        if self.imu_noise_scale == 1.0 and self.imu_walk_scale == 1.0 and self.gravity is None:
            return noise
        w, r = self.imu_noise_scale, self.imu_walk_scale
        return dataclasses.replace(
            noise, acc_noise_density=noise.acc_noise_density * w,
            gyro_noise_density=noise.gyro_noise_density * w,
            acc_random_walk=noise.acc_random_walk * r, gyro_random_walk=noise.gyro_random_walk * r,
            gravity=noise.gravity if self.gravity is None else self.gravity)


@dataclass
class KeyframeState:
    """A keyframe's state besides its pose (which the patch graph holds)."""

    v: np.ndarray
    ba: np.ndarray
    bg: np.ndarray
    bpa: np.ndarray  # predicted bias of the interval that starts here (and its prior mean)
    bpg: np.ndarray
    still: bool = False


@dataclass(frozen=True)
class _SmoothingInputs:
    """What the smoothing of the frames before the window reads, kept for its second run."""

    anchor: int  # frame id of the anchor keyframe
    frames: list[int]  # the frames smoothed, oldest first
    poses: list[tuple[np.ndarray, np.ndarray]]  # their aligned visual poses (R_wb, p_wb)
    imu: list[ImuSamples]  # imu[k] from frames[k] to the next frame (the last: the anchor)
    visual: list[bool] | None  # False: no visual relative pose leaves that frame


class VisualInertialOdometry(VisualOdometry):
    """Feeds undistorted frames and their IMU through the front end and the VIBA window."""

    def __init__(self, frontend: Frontend, intrinsics: np.ndarray, T_bc: np.ndarray,
                 image_size: tuple[int, int], imu_params: ImuNoise,
                 config: VioConfig | None = None, bias_net: BiasNet | None = None,
                 record_edges: bool = False, learning: OnlineLearner | None = None,
                 bias_source: BiasSource | None = None, device: str | torch.device = "cpu"
                 ) -> None:
        self.vcfg = config or VioConfig()
        # where the torch window solver, the learning's replica of it and the bias GRU run;
        # the graph, the keyframe states and GTSAM stay on the CPU (avio.devices)
        self.device = resolve_device(device)
        super().__init__(frontend, intrinsics, T_bc, image_size, self.vcfg.tracking,
                         record_edges=record_edges, learning=learning)
        self.params = imu_params = self.vcfg.imu_noise(imu_params)
        self.imu_cfg = ImuConfig(
            noise=imu_params,
            bias_prior_sigma_acc=self.vcfg.bias_prior_sigma_acc,
            bias_prior_sigma_gyro=self.vcfg.bias_prior_sigma_gyro)
        self.solve_cfg = SolveConfig(
            mode=self.vcfg.solve_mode, iters=self.vcfg.ba_iters, damping=self.vcfg.damping,
            first_rot_sigma=self.vcfg.first_rot_sigma,
            first_tilt_sigma=self.vcfg.first_tilt_sigma,
            first_trans_sigma=self.vcfg.first_trans_sigma,
            first_vel_sigma=self.vcfg.first_vel_sigma,
            zero_velocity_sigma=self.vcfg.zero_velocity_sigma,
            bias_chain=self.vcfg.bias_chain and self.vcfg.solve_mode == "learned")
        if self.vcfg.imu_bias == "learned":
            self.bias_net = bias_net if bias_net is not None else BiasNet()
            self.bias_net.eval().to(self.device)
        else:
            self.bias_net = None
        if bias_source is not None and self.bias_net is None:
            raise ConfigError("a bias source replaces the learned bias: it needs imu_bias "
                              "'learned'")
        self.bias_source = bias_source
        self.T_bc_np = np.asarray(T_bc, dtype=np.float64)
        self.imu = ImuBuffer()
        self.states: dict[int, KeyframeState] = {}
        self.prior: MarginalPrior | None = None
        self.vio_ready = False
        self.init: dict | None = None
        self.init_attempts: list[dict] = []
        self.reinitialisations: list[dict] = []
        self.keyframe_log: list[dict] = []
        self.zero_velocity_frames = 0
        self.still_released = 0  # still flags taken back (still_release_s)
        self.skipped: list[int] = []  # ids of frames not tracked because they barely moved
        self._first_t_ns: int | None = None
        self._first_id: int | None = None
        self._vo_start: tuple[int, int] | None = None  # (frame id, t_ns) of the VO bootstrap
        self._last_attempt_ns: int | None = None
        self._guessed: set[int] = set()  # frames given their predecessor's pose before init
        self.bootstrap_restarts: list[dict] = []
        self._wrong_sign = 0  # alignments in a row with a confidently negative scale
        self._restart_id: int | None = None  # first frame of the current bootstrap if restarted
        self._smoothing_inputs: _SmoothingInputs | None = None  # for the re-smoothing
        # the last solved round's matches (edges, targets, weights, source frame ids): what
        # the marginalisation of the oldest keyframe linearises its patches' factors with
        self._last_match: tuple[Edges, torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        # called with (frame ids, window, solution) after every accepted VIBA round (observers:
        # avio.learning.teacher.WindowRecorder); they must not change what they are handed
        self.solved_listeners: list[Callable[[list[int], Window, Window], None]] = []

    # ----------------------------------------------------------------------------- tracking
    def track(self, frame_id: int, t_ns: int, image: np.ndarray | Callable[[], np.ndarray],
              imu: ImuSamples | None = None) -> None:
        """Process one undistorted grey frame with the IMU samples since the previous frame.

        ``image`` may be a function that reads it: it is called only if the frame is tracked
        (a frame that barely moved is never read). If it raises ImageError, the tracker is left
        as before the call and the caller hands the IMU on with the next frame."""
        if imu is None:
            raise ConfigError("visual-inertial tracking needs the IMU of every frame")
        if not self.vio_ready:
            t0 = time.perf_counter()
            image = _read(image)
            self.times.add("read", t0)
        self.imu.add(frame_id, imu)
        if self._first_t_ns is None:
            self._first_t_ns, self._first_id = int(t_ns), int(frame_id)
        if self.vio_ready:
            self._track_vio(frame_id, t_ns, image)
        else:
            super().track(frame_id, t_ns, image)
            self._try_initialise(frame_id, t_ns)
        if self.vio_ready:
            self.imu.prune_before(self.graph.frame_ids[0])
        else:  # the alignment looks back up to init_max_window_s
            self.imu.prune_older_than(int(t_ns) - int((self.vcfg.init_max_window_s + 1) * 1e9))

    def _track_vio(self, frame_id: int, t_ns: int,
                   image: np.ndarray | Callable[[], np.ndarray]) -> None:
        g, cfg = self.graph, self.vcfg
        t0 = time.perf_counter()
        last = g.frame_ids[-1]
        s = self.states[last]
        samples = self.imu.between(last, frame_id)
        ref_ba, ref_bg = self._bias_input(s)
        bpa, bpg = self._predict_bias(samples, ref_ba, ref_bg)
        R, p, v = propagate(g.R[-1].numpy(), g.t[-1].numpy(), s.v, samples, bpa, bpg,
                            self.params)
        g.add_frame(frame_id, t_ns, torch.as_tensor(R), torch.as_tensor(p))
        if self._skip(frame_id, t_ns):
            self.times.add("propagate", t0)
            return
        t0 = self.times.add("propagate", t0)
        try:
            image = _read(image)
        except ImageError:
            g.remove_frame(frame_id)
            self.imu.discard(frame_id)
            raise
        t0 = self.times.add("read", t0)
        s.bpa, s.bpg = bpa, bpg
        if self.bias_net is not None:
            s.ba, s.bg = bpa.copy(), bpg.copy()
        self.states[frame_id] = KeyframeState(v, bpa.copy(), bpg.copy(), bpa.copy(),
                                              bpg.copy())
        t0 = self.times.add("propagate", t0)
        self._add_image(frame_id, image)
        t0 = self.times.add("encode", t0)
        uv = self.frontend.select_patches(frame_id, self.cfg.patches_per_frame, self.gen)
        d = torch.full((uv.shape[0],), self._recent_inv_depth(), dtype=torch.float64)
        g.add_patches(frame_id, uv.double(), d)
        t0 = self.times.add("propagate", t0)
        last_round = None
        for _ in range(self.cfg.updates):
            last_round = self._vio_round(cfg.ba_iters, detect_still=True)
            if last_round is None:
                break
        if (self.edge_log is not None and last_round is not None
                and frame_id % self.edge_log.every == 0):
            self._log_edges(frame_id, *last_round[:2])
        if last_round is None:
            self._reinitialise(frame_id, "tracking lost")
        t0 = time.perf_counter()
        self._keyframe_step()
        t0 = self.times.add("bookkeeping", t0)
        while len(g) > self.cfg.window:
            self._retire_oldest()
        t0 = self.times.add("marginalise", t0)
        self._keep_learning_images()
        self.times.add("bookkeeping", t0)
        self.times.frames += 1

    def _skip(self, frame_id: int, t_ns: int) -> bool:
        """Leave out the newest frame (just added to the graph at its IMU prediction) when the
        newest keyframe's patches barely move into it (``VioConfig.skip_flow_frac``)."""
        cfg, g = self.vcfg, self.graph
        # ids count frames: at most max_skipped_run since the newest keyframe (after standing
        # still the newest keyframe is old, and a long IMU-only prediction drifts)
        run = cfg.max_skipped_run
        if self.states[g.frame_ids[-2]].still:
            # at rest the zero-velocity priors of tracked frames hold the position: at least
            # every other frame keeps one (two skips in a row drifted 2.6 cm in 4.7 s of V1_01)
            run = min(run, 1)
        if cfg.skip_flow_frac <= 0 or frame_id - g.frame_ids[-2] > run:
            return False
        n = len(g)
        if g.mean_flow(n - 2, n - 1, self.K, self.T_bc) >= cfg.skip_flow_frac * self.size[0]:
            return False
        self.history.set_relative(frame_id, t_ns, g.frame_ids[-2], g.R[-2], g.t[-2], g.R[-1],
                                  g.t[-1])
        g.remove_frame(frame_id)
        self.skipped.append(int(frame_id))
        self.times.frames += 1
        return True

    def _bias_input(self, newest: KeyframeState) -> tuple[np.ndarray, np.ndarray]:
        """The previous VIBA bias the GRU starts from (learned mode): the mean over the window
        keyframes that saw an IMU interval (``bias_input: window_mean``), or the newest such
        keyframe's (``previous``). The random-walk mode keeps the newest keyframe's."""
        g = self.graph
        if self.bias_net is None or len(g) < 2:
            return newest.ba, newest.bg
        # The newest keyframe's bias has no IMU factor yet: it is no VIBA estimate.
        ids = g.frame_ids[:-1] if self.vcfg.bias_input == "window_mean" else g.frame_ids[-2:-1]
        return (np.mean([self.states[f].ba for f in ids], axis=0),
                np.mean([self.states[f].bg for f in ids], axis=0))

    def _predict_bias(self, samples: ImuSamples, ba: np.ndarray, bg: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Bias of the interval ``samples``: the GRU's prediction from the previous VIBA bias
        (learned; ``bias_source`` instead of the GRU where given) or that bias itself (random
        walk)."""
        if self.bias_net is None:
            return ba.copy(), bg.copy()
        if self.bias_source is not None:
            return self.bias_source(samples, ba, bg)
        acc, gyro, _, mask = padded_intervals([samples])
        dev = self.device
        with torch.no_grad():
            pa, pg = self.bias_net(torch.as_tensor(acc, dtype=torch.float32, device=dev),
                                   torch.as_tensor(gyro, dtype=torch.float32, device=dev),
                                   torch.as_tensor(mask, device=dev),
                                   torch.as_tensor(ba[None], dtype=torch.float32, device=dev),
                                   torch.as_tensor(bg[None], dtype=torch.float32, device=dev))
        return pa[0].double().cpu().numpy(), pg[0].double().cpu().numpy()

    def _vio_round(self, iters: int, detect_still: bool = False
                   ) -> tuple[Edges, object, torch.Tensor] | None:
        """Front end on all edges, then ``iters`` GN iterations of VIBA; None when track is
        lost (too few edges, a non-finite or implausible solution: the window is unchanged)."""
        g = self.graph
        matched = self._match()
        if matched is None or len(matched[0]) < self.vcfg.min_edges:
            return None
        edges, pred, weight = matched
        target = pred.target_uv.double()
        if detect_still:
            self._detect_still(edges, target)
        t0 = time.perf_counter()
        window = self._window(edges, target, weight, prior=self.prior)
        try:
            out = self._solve(window, iters)
        except AvioError as exc:
            log.warning("VIBA failed at frame %d: %s", g.frame_ids[-1], exc)
            self.times.add("solver", t0)
            return None
        self.times.add("solver", t0)
        if not self._plausible(out, edges, target):
            return None
        self._read_back(out)
        self._last_match = (edges, target, weight, g.patch_frame[edges.patch].clone())
        for listener in self.solved_listeners:
            listener(list(g.frame_ids), window, out)
        if self.learning is not None:
            t0 = time.perf_counter()
            self._feed_back(window, out, iters)
            self.times.add("learning", t0)
        self.times.edges += len(edges)
        self.times.rounds += 1
        return edges, pred, weight

    def _feed_back(self, window: Window, out: Window, iters: int) -> None:
        """Online learning from this round: the photometric loss of the torch replica's two
        iterations from the same start on the matches with gradients, and the IMU loss of the
        optimised states with the bias re-predicted from the previous VIBA biases."""
        learning = self.learning
        m = self._grad
        if m is not None:
            cfg = dataclasses.replace(self.solve_cfg, iters=iters)
            tw = self._torch_window(window, cfg)
            tw.target_uv, tw.weight = m.target.to(self.device), m.weight.to(self.device)
            sol = window_gauss_newton(tw, cfg)
            learning.visual_feedback(self.graph.frame_ids, sol.R_wb, sol.t_wb, sol.inv_depth,
                                     tw.patch_uv, tw.patch_frame, tw.edge_patch, tw.edge_dst,
                                     self.K, self.T_bc, tw.target_uv, m.jittered,
                                     m.conf_drift, tw.weight, m.confidence)
            self._grad = None
        if learning.learns("imu") and out.n_frames >= 2:
            prev = np.r_[0, np.arange(out.n_frames - 2)]  # keyframe before each interval's start
            states = (out.R_wb[:-1], out.t_wb[:-1], out.v_w[:-1], out.R_wb[1:], out.t_wb[1:],
                      out.v_w[1:])
            learning.imu_feedback(window.imu_acc, window.imu_gyro, window.imu_dt,
                                  window.imu_mask, out.bias_acc[prev], out.bias_gyro[prev],
                                  states, self.params, list(self.graph.frame_ids))

    def _detect_still(self, edges: Edges, target_uv: torch.Tensor) -> None:
        """Flag the newest frame as standing still when the IMU of the last
        ``still_window_s`` is still and the oldest window frame's patches barely moved into it
        (a baseline of at least ``still_window_s``: slow starts are not mistaken for rest).
        A frame that is not, after one that was, releases the flags of the last
        ``still_release_s``."""
        g = self.graph
        if len(g) < 2:
            return
        newest = g.frame_ids[-1]
        if self._is_still(edges, target_uv):
            self.states[newest].still = True
            self.states[newest].v = np.zeros(3)
            self.zero_velocity_frames += 1
        elif self.vcfg.still_release_s > 0 and self.states[g.frame_ids[-2]].still:
            since = g.t_ns[-1] - int(round(self.vcfg.still_release_s * 1e9))
            for f, t in zip(g.frame_ids[:-1], g.t_ns[:-1], strict=True):
                if t >= since and self.states[f].still:
                    self.states[f].still = False
                    self.zero_velocity_frames -= 1
                    self.still_released += 1

    def _is_still(self, edges: Edges, target_uv: torch.Tensor) -> bool:
        """Both stillness tests of :meth:`_detect_still` on the newest frame."""
        g = self.graph
        newest = g.frame_ids[-1]
        if not is_still(self.imu.recent(newest, self.vcfg.still_window_s)):
            return False
        src = g.patch_frame[edges.patch]
        into = edges.dst_id == newest
        if not bool(into.any()):
            return False
        # the longest baseline the edges have: the oldest frame whose patches reach the newest
        # (the oldest window frame's unless the edge budget or thinning left it out)
        oldest = int(src[into].min())
        if (g.t_ns[-1] - g.t_ns[g.local_index(oldest)]) * 1e-9 < self.vcfg.still_window_s:
            return False
        sel = (src == oldest) & into
        flow = (target_uv[sel] - g.patch_uv[edges.patch[sel]]).norm(dim=-1)
        return float(flow.median()) < self.vcfg.still_flow_px

    def _window(self, edges: Edges | None = None, target_uv: torch.Tensor | None = None,
                weight: torch.Tensor | None = None, n_frames: int | None = None,
                prior: MarginalPrior | None = None) -> Window:
        """The backend's Window of the first ``n_frames`` (default all) graph frames, their
        states and IMU, with the given matches (without ``edges``: no patches, no edges)."""
        g = self.graph
        n = len(g) if n_frames is None else n_frames
        ids = g.frame_ids[:n]
        st = [self.states[f] for f in ids]
        intervals = [self.imu.between(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True)]
        if intervals:
            acc, gyro, dt, mask = padded_intervals(intervals)
        else:
            acc, gyro, dt, mask = (np.zeros((0, 1, 3)), np.zeros((0, 1, 3)), np.ones((0, 1)),
                                   np.zeros((0, 1), dtype=bool))
        if edges is None:
            vis = {"inv_depth": np.zeros(0), "patch_uv": np.zeros((0, 2)),
                   "patch_frame": np.zeros(0, dtype=np.int64),
                   "edge_patch": np.zeros(0, dtype=np.int64),
                   "edge_dst": np.zeros(0, dtype=np.int64), "target_uv": np.zeros((0, 2)),
                   "weight": np.zeros((0, 2))}
        else:
            vis = {"inv_depth": g.inv_depth.numpy().copy(),
                   "patch_uv": g.patch_uv.numpy().copy(),
                   "patch_frame": g.patch_local_frame().numpy().astype(np.int64),
                   "edge_patch": edges.patch.numpy().astype(np.int64),
                   "edge_dst": edges.dst_local.numpy().astype(np.int64),
                   "target_uv": target_uv.numpy().copy(), "weight": weight.numpy().copy()}
        stack = lambda name: np.stack([getattr(s, name) for s in st])  # noqa: E731
        return Window(
            t_ns=np.asarray(g.t_ns[:n], dtype=np.int64), R_wb=g.R[:n].numpy().copy(),
            t_wb=g.t[:n].numpy().copy(), v_w=stack("v"), bias_acc=stack("ba"),
            bias_gyro=stack("bg"), **vis, intrinsics=self.K.numpy().copy(),
            image_size=np.array(self.size, dtype=np.float64), T_bc=self.T_bc_np.copy(),
            imu_acc=acc, imu_gyro=gyro, imu_dt=dt, imu_mask=mask,
            bias_pred_acc=stack("bpa"), bias_pred_gyro=stack("bpg"), imu=self.imu_cfg,
            prior=prior, zero_velocity=np.array([s.still for s in st], dtype=bool))

    def _solve(self, window: Window, iters: int) -> Window:
        """``iters`` GN iterations of VIBA on ``window`` with the configured backend."""
        cfg = dataclasses.replace(self.solve_cfg, iters=iters)
        if self.vcfg.backend == "gtsam":
            return solve_window(window, cfg, with_cost=False).window
        sol = window_gauss_newton(self._torch_window(window, cfg), cfg)
        # the solution back to the host: the graph and the keyframe states are numpy
        return window.with_states(*(x.detach().cpu().numpy() for x in (
            sol.R_wb, sol.t_wb, sol.v_w, sol.bias_acc, sol.bias_gyro, sol.inv_depth)))

    def _torch_window(self, window: Window, cfg: SolveConfig) -> TorchWindow:
        """``window`` as the torch replica's tensors on the tracker's device."""
        return TorchWindow.from_window(window, device=self.device,
                                       random_walk=cfg.mode == "random_walk")

    def _plausible(self, out: Window, edges: Edges, target_uv: torch.Tensor) -> bool:
        """False for a non-finite, too fast or badly fitting solution (lost track)."""
        arrays = (out.R_wb, out.t_wb, out.v_w, out.bias_acc, out.bias_gyro, out.inv_depth)
        if not all(np.isfinite(a).all() for a in arrays):
            log.warning("VIBA gave non-finite states at frame %d", self.graph.frame_ids[-1])
            return False
        if float(np.linalg.norm(out.v_w, axis=1).max()) > self.vcfg.max_speed:
            log.warning("VIBA speed above %.1f m/s at frame %d", self.vcfg.max_speed,
                        self.graph.frame_ids[-1])
            return False
        src = torch.as_tensor(out.patch_frame)[edges.patch]
        uv, front = reproject(torch.as_tensor(out.R_wb), torch.as_tensor(out.t_wb),
                              self.T_bc, self.K, torch.as_tensor(out.patch_uv)[edges.patch],
                              torch.as_tensor(out.inv_depth)[edges.patch].clamp_min(1e-6),
                              src, edges.dst_local)
        res = (uv - target_uv).norm(dim=-1)[front]
        if res.numel() == 0 or float(res.median()) > (self.vcfg.max_median_residual_frac
                                                       * self.size[0]):
            log.warning("VIBA residuals exploded at frame %d", self.graph.frame_ids[-1])
            return False
        return True

    def _read_back(self, out: Window) -> None:
        """Write a solution's states into the graph and the keyframe states."""
        g, cfg = self.graph, self.cfg
        g.R = torch.as_tensor(out.R_wb, dtype=torch.float64)
        g.t = torch.as_tensor(out.t_wb, dtype=torch.float64)
        g.inv_depth = torch.as_tensor(out.inv_depth, dtype=torch.float64).clamp(
            cfg.min_inv_depth, cfg.max_inv_depth)
        for k, fid in enumerate(g.frame_ids):
            s = self.states[fid]
            s.v, s.ba, s.bg = out.v_w[k].copy(), out.bias_acc[k].copy(), out.bias_gyro[k].copy()

    # --------------------------------------------------------------------------- keyframes
    def _keyframe_step(self) -> None:
        """DPVO's culling (never more than ``max_keyframe_gap`` frames apart); the culled
        frame's state leaves with it (its IMU is re-cut across it from the raw samples)."""
        before = list(self.graph.frame_ids)
        super()._keyframe_step()
        if self.vio_ready:
            if self.prior is not None:
                for k in [k for k, f in enumerate(before) if f not in self.graph.frame_ids][::-1]:
                    self.prior = drop_prior_frame(self.prior, k)
            self._forget_states()

    def _retire_oldest(self) -> None:
        """The oldest keyframe leaves: after initialisation (``window_prior: marginal``) it is
        marginalised into a prior on the remaining keyframes (see ``_marginal_prior``)."""
        if self.vio_ready and len(self.graph) >= 2:
            self._resmooth_at_anchor()
            if self.vcfg.window_prior == "marginal":
                self.prior = self._marginal_prior()
            self._log_keyframe(0)
        super()._retire_oldest()
        if self.vio_ready:
            self._forget_states()

    def _resmooth_at_anchor(self) -> None:
        """When the initialisation's anchor keyframe leaves, smooth the frames before it once
        more from its final state (``init_resmoothing``)."""
        inputs, self._smoothing_inputs = self._smoothing_inputs, None
        if inputs is None:
            return
        if self.graph.frame_ids[0] != inputs.anchor or inputs.anchor not in self.states:
            return  # the anchor was culled or the window restarted
        self._apply_smoothing(inputs)
        self.init["resmoothed_frames"] = len(inputs.frames)

    def _marginal_prior(self) -> MarginalPrior | None:
        """The prior left on the remaining keyframes by marginalising keyframe 0 (its pose,
        velocity and bias, and its patches' inverse depths) with every factor touching them:
        its patches' reprojection factors (the last solved round's matches), its IMU factor,
        its bias prior and the previous prior, linearised at the current estimate."""
        if self.prior is not None and 0 not in self.prior.frames:
            log.warning("the window prior no longer touches the oldest keyframe; dropped")
            self.prior = None
        edges, target, weight = self._oldest_matches()
        window = self._window(edges, target, weight, prior=self.prior)
        try:
            return marginalize_oldest(window, self.solve_cfg).prior
        except AvioError as exc:
            log.warning("marginalisation failed (%s); the window keeps no prior", exc)
            return None

    def _oldest_matches(self) -> tuple[Edges | None, torch.Tensor | None, torch.Tensor | None]:
        """The last solved round's matches of the oldest keyframe's patches into frames still
        in the window (its patches come first in the graph, so their indices hold)."""
        g = self.graph
        if self._last_match is None:
            return None, None, None
        edges, target, weight, src = self._last_match
        live = torch.as_tensor(g.frame_ids, dtype=torch.long)
        sel = (src == g.frame_ids[0]) & torch.isin(edges.dst_id, live)
        sel &= edges.patch < g.n_patches
        patch = edges.patch[sel]
        if not bool((g.patch_frame[patch] == g.frame_ids[0]).all()):
            return None, None, None  # the graph's patches moved: no visual factor enters
        lut = {fid: k for k, fid in enumerate(g.frame_ids)}
        dst_id = edges.dst_id[sel]
        dst = torch.tensor([lut[int(f)] for f in dst_id.tolist()], dtype=torch.long)
        return Edges(patch, dst, dst_id, edges.init_uv[sel]), target[sel], weight[sel]

    def _forget_states(self) -> None:
        live = set(self.graph.frame_ids)
        for fid in [f for f in self.states if f not in live]:
            del self.states[fid]

    def _log_keyframe(self, k: int) -> None:
        g = self.graph
        fid = g.frame_ids[k]
        s = self.states[fid]
        self.keyframe_log.append({
            "frame": fid, "t_ns": g.t_ns[k], "p": g.t[k].numpy().copy(),
            "R": g.R[k].numpy().copy(), "v": s.v.copy(), "ba": s.ba.copy(), "bg": s.bg.copy(),
            "still": s.still})

    def keyframes(self) -> list[dict]:
        """Every keyframe's last state (those that left the window, then the window's)."""
        current = []
        for k in range(len(self.graph)):
            if self.graph.frame_ids[k] in self.states:
                self._log_keyframe(k)
                current.append(self.keyframe_log.pop())
        return self.keyframe_log + current

    # --------------------------------------------------------------------- initialisation
    def _drop_newest_while_static(self) -> None:
        """As the bootstrap drops it, and remember it: its pose (its predecessor's) is no
        estimate, so the alignment leaves it out."""
        self._guessed.add(self.graph.frame_ids[-1])
        super()._drop_newest_while_static()

    def _try_initialise(self, frame_id: int, t_ns: int) -> None:
        """Static initialisation when the first seconds are still, else dynamic alignment
        once the visual bootstrap has tracked long enough; refusals are logged and retried."""
        cfg = self.vcfg
        if self.initialized and self._vo_start is None:
            self._vo_start = (self.graph.frame_ids[0], self.graph.t_ns[0])
        elapsed = (t_ns - self._first_t_ns) * 1e-9
        if self.init_attempts == [] and not self.initialized and elapsed >= cfg.static_window_s:
            samples = self.imu.since(self._first_id, frame_id)
            st = static_initialize(samples, gravity=self.params.gravity)
            self.init_attempts.append({"kind": "static", "frame": frame_id, "t_s": elapsed,
                                       "ok": st is not None,
                                       "reason": "" if st is not None else "IMU not still"})
            if st is not None:
                self._static_init(frame_id, t_ns, st)
                return
        if not self.initialized or self._vo_start is None:
            return
        span = (t_ns - self._vo_start[1]) * 1e-9
        if span < cfg.init_window_s:
            return
        if self._last_attempt_ns is not None and (t_ns - self._last_attempt_ns) * 1e-9 < \
                cfg.init_retry_s:
            return
        self._last_attempt_ns = int(t_ns)
        self._dynamic_init(frame_id, t_ns)

    def _static_init(self, frame_id: int, t_ns: int, st: StaticInit) -> None:
        """Every frame so far at rest in a gravity-aligned world: R from gravity, p = 0,
        v = 0, gyro bias from the IMU; zero-velocity priors until the camera moves."""
        g = self.graph
        R0 = torch.as_tensor(np.asarray(st.R_wb, dtype=np.float64))
        zero = torch.zeros(3, dtype=torch.float64)
        hist = PoseHistory()
        for fid, tt in self.history.t_ns.items():
            hist.set_absolute(fid, tt, R0, zero)
        self.history = hist
        g.R = R0.expand(len(g), 3, 3).clone()
        g.t = torch.zeros(len(g), 3, dtype=torch.float64)
        ba = np.asarray(st.bias_acc, dtype=np.float64)
        bg = np.asarray(st.bias_gyro, dtype=np.float64)
        self.states = {fid: KeyframeState(np.zeros(3), ba.copy(), bg.copy(), ba.copy(),
                                          bg.copy(), still=True) for fid in g.frame_ids}
        self.initialized = True
        self._finish_init("static", frame_id, t_ns, {})

    def _dynamic_init(self, frame_id: int, t_ns: int) -> None:
        """Visual-inertial alignment of the bootstrap's frames since it started."""
        cfg = self.vcfg
        window = self.graph.pose_map()
        times = {**self.history.t_ns, **dict(zip(self.graph.frame_ids, self.graph.t_ns,
                                                  strict=True))}
        lo = max(self._vo_start[1], t_ns - int(cfg.init_max_window_s * 1e9))
        ids = spaced_frames(sorted(f for f, tt in times.items()
                                   if tt >= lo and f >= self._vo_start[0]
                                   and f not in self._guessed),
                            times, cfg.init_align_spacing_s)
        poses = [self.history.resolve(f, window) for f in ids]
        R_vis = torch.stack([q[0] for q in poses]).numpy()
        p_vis = torch.stack([q[1] for q in poses]).numpy()
        t_sel = np.array([times[f] for f in ids], dtype=np.int64)
        imu = [self.imu.between(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True)]
        res = align_visual_inertial(t_sel, R_vis, p_vis, self.T_bc_np, imu, self.params,
                                    min_scale=cfg.init_min_scale,
                                    max_gravity_error=cfg.init_max_gravity_error,
                                    max_residual=cfg.init_max_residual,
                                    max_scale_rel_std=cfg.init_max_scale_std)
        elapsed = (t_ns - self._first_t_ns) * 1e-9
        entry = {"kind": "dynamic", "frame": frame_id, "t_s": elapsed, "ok": bool(res.ok),
                 "reason": res.reason, "frames": len(ids), "scale": float(res.scale),
                 "scale_rel_std": float(res.scale_rel_std), "residual": float(res.residual)}
        self.init_attempts.append(entry)
        if not res.ok:
            log.info("alignment refused at frame %d: %s", frame_id, res.reason)
            wrong = res.scale < 0 and res.scale_rel_std * WRONG_SIGN_SIGMAS <= 1.0
            self._wrong_sign = self._wrong_sign + 1 if wrong else 0
            if cfg.init_restart_after and self._wrong_sign >= cfg.init_restart_after:
                self._restart_bootstrap(frame_id, elapsed)
            return
        self._apply_alignment(ids, res)
        self._finish_init("dynamic", frame_id, t_ns, {
            "scale": float(res.scale), "bias_gyro": [float(x) for x in res.bias_gyro],
            "frames": len(ids)})

    def _apply_alignment(self, ids: list[int], res: AlignmentResult) -> None:
        """Map the bootstrap's frames (window and history) into the gravity-aligned metric
        world: camera centres as the alignment maps map points, rotations by R_wv; inverse
        depths / s."""
        t_bc = self.T_bc_np[:3, 3]
        R_wv = np.asarray(res.R_wv)

        def to_world(R: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            Rn, pn = R.numpy(), p.numpy()
            Rw = R_wv @ Rn
            pw = res.point_to_world(pn + Rn @ t_bc) - Rw @ t_bc
            return torch.as_tensor(Rw), torch.as_tensor(pw)

        g = self.graph
        window = g.pose_map()
        hist = PoseHistory()
        for fid, tt in self.history.t_ns.items():
            R, p = to_world(*self.history.resolve(fid, window))
            if fid in self.history.relative:
                ref = self.history.relative[fid][0]
                Rr, pr = to_world(*self.history.resolve(ref, window))
                hist.set_relative(fid, tt, ref, Rr, pr, R, p)
            else:
                hist.set_absolute(fid, tt, R, p)
        self.history = hist
        Rs, ps = zip(*(to_world(g.R[k], g.t[k]) for k in range(len(g))), strict=True)
        g.R, g.t = torch.stack(Rs), torch.stack(ps)
        g.inv_depth = torch.as_tensor(res.metric_inverse_depth(g.inv_depth.numpy()))
        vel = {fid: res.v_w[i] for i, fid in enumerate(ids)}
        ba = np.asarray(res.bias_acc, dtype=np.float64)
        bg = np.asarray(res.bias_gyro, dtype=np.float64)
        self.states = {}
        for k, fid in enumerate(g.frame_ids):
            v = vel.get(fid)
            if v is None:  # not among the aligned frames: finite difference of the poses
                j = min(k + 1, len(g) - 1)
                i = j - 1
                dt = (g.t_ns[j] - g.t_ns[i]) * 1e-9
                v = ((g.t[j] - g.t[i]) / dt).numpy()
            self.states[fid] = KeyframeState(np.asarray(v, dtype=np.float64), ba.copy(),
                                             bg.copy(), ba.copy(), bg.copy())

    def _restart_bootstrap(self, frame_id: int, elapsed: float) -> None:
        """Start the visual bootstrap again from the newest frame: the older ones leave the
        window with their poses and no later alignment uses them; the smoothing at the
        initialisation poses them from the IMU alone (their visual poses are of the broken
        bootstrap), as far back as the IMU is still buffered (``init_max_window_s`` + 1 s)."""
        g = self.graph
        while len(g) > 1:
            super()._retire_oldest()
        self._restart_id = g.frame_ids[0]
        self.initialized = False
        self._vo_start = None
        self._last_attempt_ns = None
        self._wrong_sign = 0
        self.bootstrap_restarts.append({"frame": int(frame_id), "t_s": elapsed})
        log.warning("restarted the visual bootstrap at frame %d: its translation opposes the "
                    "IMU's", frame_id)

    def _finish_init(self, kind: str, frame_id: int, t_ns: int, extra: dict) -> None:
        """Switch to VIBA: one full solve of the window (first-keyframe priors as gauge)."""
        self.vio_ready = True
        self.prior = None
        # the first keyframe's roll and pitch prior (rad; None: first_rot_sigma)
        tilt = self.vcfg.first_tilt_sigma
        if kind == "static" and self.vcfg.static_tilt_sigma is not None:
            tilt = self.vcfg.static_tilt_sigma
        self.solve_cfg = dataclasses.replace(self.solve_cfg, first_tilt_sigma=tilt)
        self.init = {"kind": kind, "frame": int(frame_id), "t_ns": int(t_ns),
                     "t_s": (t_ns - self._first_t_ns) * 1e-9, "tilt_sigma": tilt, **extra}
        log.info("initialised (%s) at frame %d", kind, frame_id)
        if len(self.graph) >= 2:
            self._vio_round(self.vcfg.init_ba_iters)
            if kind == "dynamic" and self.vcfg.init_smoothing:
                self._smooth_before_window()

    def _smooth_before_window(self) -> None:
        """The frames before the window (back to the first one whose IMU is still buffered)
        smoothed with the IMU against the oldest keyframe's solved state; they become absolute
        poses (see vio.init_smoothing)."""
        g = self.graph
        window = g.pose_map()
        anchor = g.frame_ids[0]
        ids = sorted(f for f in self.history.t_ns if f not in window and f < anchor)
        chain = []  # the contiguous run of frames with IMU up to the anchor
        for f in reversed(ids):
            if f not in self.imu:
                break
            chain.insert(0, f)
        if not chain or anchor not in self.states:
            return
        nxt = [*chain[1:], anchor]
        try:
            imu = [self.imu.between(a, b) for a, b in zip(chain, nxt, strict=True)]
        except DataError:  # a gap in the buffered IMU: keep the aligned poses
            return
        poses = [tuple(x.numpy() for x in self.history.resolve(f, window)) for f in chain]
        # frames of a restarted bootstrap's broken predecessor: no visual relative pose
        visual = (None if self._restart_id is None
                  else [f >= self._restart_id for f in chain])
        inputs = _SmoothingInputs(anchor, chain, poses, imu, visual)
        self._apply_smoothing(inputs)
        if self.vcfg.init_resmoothing:  # kept for the second run at the anchor's marginalisation
            self._smoothing_inputs = inputs

    def _apply_smoothing(self, inputs: _SmoothingInputs) -> None:
        """Smooth ``inputs.frames`` against the anchor, the window's oldest keyframe, at its
        current state, and write their poses into the history."""
        g = self.graph
        st = self.states[g.frame_ids[0]]
        out = smooth_before_anchor(np.array([self.history.t_ns[f] for f in inputs.frames]),
                                   inputs.poses, inputs.imu, (g.R[0].numpy(), g.t[0].numpy()),
                                   st.v, (st.ba, st.bg), self.params, visual=inputs.visual)
        for f, (R, p) in zip(inputs.frames, out, strict=True):
            self.history.set_absolute(f, self.history.t_ns[f], torch.as_tensor(R),
                                      torch.as_tensor(p))

    def _reinitialise(self, frame_id: int, reason: str) -> None:
        """Restart the window from its newest (IMU-propagated) state: older keyframes leave
        with their current poses, the prior is dropped, and a fresh gauge starts there."""
        g = self.graph
        while len(g) > 1:
            self._log_keyframe(0)
            super()._retire_oldest()
        self._forget_states()
        self.prior = None
        self._last_match = None
        self.reinitialisations.append({"frame": int(frame_id), "reason": reason})
        log.warning("re-initialised the window at frame %d (%s)", frame_id, reason)
