"""The adaptive mode (paper Sec. 4.2): replay a sequence for epochs, learning while tracking,
with the safety gate; log, checkpoint, resume. It runs beside the tracker; what measures it
(ATE against ground truth, plots, the Table 3 ablation) is ``avio.eval.adaptation``, which hands
its ``measure`` in.

One epoch = one tracked pass over the adaptation sequence with learning on (off in the gate's
held-out frames), then, with the gate on, a frozen pass of the candidate that the gate keeps or
rolls back. Epoch 0 is the pre-trained system tracked without learning (the "before"). With
the smoothing teacher on, the frozen pass before each learning epoch (epoch 0's, then each kept
candidate's) is recorded and smoothed whole into the next epoch's teacher; with replay on, a
buffer of pre-training clips is built once before epoch 0 (``replay_buffer``). After
every epoch: a row per sequence in ``adapt_log.csv``, the adapted weights, the trajectory,
TensorBoard scalars and ``checkpoint.pt`` (both predictors, their optimisers, the log, the
gate's state), all written atomically, so ``resume`` continues after a crash or kill -9 losing
at most the epoch in progress.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import logging
import os
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avio.config_io import config_to_dict
from avio.data.sequence import Sequence, open_sequence
from avio.data.trajectory import write_tum
from avio.errors import AvioError, ConfigError, DataError
from avio.frontend.edges import Frontend
from avio.frontend.learned import LearnedFrontend
from avio.frontend.refined import RefinedFrontend
from avio.frontend.replay_samples import refiner_samples
from avio.io_utils import atomic_write_text
from avio.learning.bias_net import BiasNet
from avio.learning.checkpoint import (
    export_weights,
    load_checkpoint,
    load_frontend,
    read_metadata,
    save_checkpoint,
)
from avio.learning.frontend_net import FrontendNet
from avio.learning.gate import (
    GateConfig,
    GateDecision,
    far_view_error,
    held_out,
    learning_switches,
    local_contrast,
)
from avio.learning.online import MODULES, LearningConfig, OnlineLearner, learning_preset
from avio.learning.refiner import PhotometricRefiner
from avio.learning.replay import (
    BiasSamples,
    RefinerSamples,
    ReplayBuffer,
    bias_samples,
    ensure_replay_clips,
)
from avio.learning.teacher import SmoothingTeacher, WindowRecorder
from avio.vio.keyframe_map import MapCollector
from avio.vio.run import (
    FrameListener,
    combine_listeners,
    imu_params_of,
    run_visual_inertial,
    run_visual_odometry,
)
from avio.vio.visual_inertial import BiasSource, VioConfig
from avio.vio.visual_odometry import VoConfig

log = logging.getLogger(__name__)

# metrics of a pass (``measure(result, seq)``, e.g. ``avio.eval.odometry.evaluate_run``), or
# None without ground truth; the adaptive mode only logs them
Measure = Callable[[dict, Sequence], "dict | None"]

MODES = ("vio", "vo")
LOG_COLUMNS = ("epoch", "sequence", "role", "ate_se3_m", "ate_sim3_m", "visual_loss",
               "imu_loss", "epipolar_median_px", "visual_steps", "imu_steps", "skipped_steps",
               "rollbacks", "bias_in_ba", "imu_lr", "fps", "wall_s", "refiner_alpha",
               "gate_criterion_px", "gate_kept_px", "gate_keep", "gate_candidate_ate_se3_m",
               "gate_s", "teacher_keyframes", "teacher_cost_ratio", "teacher_s")
FRONTEND_FILE = "frontend_adapted.safetensors"
BIAS_FILE = "bias_adapted.safetensors"
REFINER_FILE = "refiner_adapted.safetensors"
CHECKPOINT_FILE = "checkpoint.pt"
KILL_AT_ENV = "AVIO_KILL_AT"  # fault injection, see kill_point


@dataclass(frozen=True)
class AdaptConfig:
    """What to adapt and how long; ``learning`` overrides the named ``preset``'s schedule."""

    epochs: int = 4
    modules: tuple[str, ...] = MODULES
    mode: str = "vio"  # vio, or vo (visual only: the visual module alone)
    preset: str = "cpu"  # learning schedule: cpu or paper (avio.learning.online.PRESETS)
    learning: LearningConfig | None = None
    max_frames: int | None = None
    eval_every: int = 1  # epochs between evaluations of the --eval sequences
    seed: int = 0
    vio: VioConfig = field(default_factory=VioConfig)
    gate: GateConfig = field(default_factory=GateConfig)

    def __post_init__(self) -> None:
        if self.epochs < 0 or self.eval_every < 1:
            raise ConfigError("epochs must be >= 0 and eval_every >= 1")
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {self.mode!r}")
        unknown = set(self.modules) - set(MODULES)
        if unknown or not self.modules:
            raise ConfigError(f"modules must be a non-empty subset of {list(MODULES)}, got "
                              f"{list(self.modules)}")
        if self.mode == "vo" and "imu" in self.modules:
            raise ConfigError("visual-only adaptation (mode vo) learns the visual module only")
        learning_preset(self.preset)
        if self.mode == "vo" and self.schedule.teacher != "none":
            raise ConfigError("the smoothing teacher solves the visual-inertial pass: it needs "
                              "mode vio")

    @staticmethod
    def config_section_base(name: str, data: Mapping[str, Any]) -> LearningConfig | None:
        """What a config file's ``learning:`` section overrides key by key: the schedule of the
        ``preset`` it names (cpu by default). Used by ``avio.config_io``."""
        if name != "learning":
            return None
        try:
            return learning_preset(str(data.get("preset", "cpu")))
        except ConfigError:
            return None  # the preset's own check reports it

    @property
    def schedule(self) -> LearningConfig:
        return self.learning if self.learning is not None else learning_preset(self.preset)


@dataclass
class Predictors:
    """The two learnable networks and where the front end's weights came from."""

    net: FrontendNet
    bias_net: BiasNet
    frontend_source: Path
    frontend_meta: dict
    refiner: PhotometricRefiner | None = None  # after the network when set
    # where the network, the bias GRU and the torch window run (the refiner's LK is numpy and
    # stays on the CPU); the files are written from the host and load on any device
    device: str = "cpu"


def load_predictors(weights: str | Path | None, bias_weights: str | Path | None,
                    refiner_weights: str | Path | None = None, device: str = "cpu"
                    ) -> Predictors:
    """The front end (shipped weights by default), the bias network (untrained: it returns
    the previous bias, i.e. random walk, until it learns) and the refiner (none by default:
    the pre-trained system has none); the two networks on ``device``."""
    from avio.learning.checkpoint import default_weights_path

    src = Path(weights) if weights else default_weights_path()
    bias = (BiasNet.load(bias_weights) if bias_weights else BiasNet()).to(device)
    refiner = PhotometricRefiner.load(refiner_weights) if refiner_weights else None
    return Predictors(load_frontend(src).to(device), bias, src, read_metadata(src), refiner,
                      device)


def _bias_in_ba(cfg: AdaptConfig, epoch: int) -> bool:
    """Whether VIBA uses the learned bias in ``epoch`` (0: the pre-trained pass, the same
    model as the first learning epochs; evaluations follow their epoch): always when the IMU module
    does not learn; otherwise after the schedule's first ``trust_bias_after`` of the epochs
    (before, the random-walk model keeps an untrained GRU out of the estimator)."""
    if "imu" not in cfg.modules:
        return cfg.vio.imu_bias == "learned"
    return epoch > cfg.schedule.trust_bias_after * cfg.epochs


def track_once(seq: Sequence, pred: Predictors, cfg: AdaptConfig, bias_in_ba: bool,
               learner: OnlineLearner | None, seed: int | None = None,
               progress: bool = False,
               wrap_frontend: Callable[[LearnedFrontend], Frontend] | None = None,
               bias_source: BiasSource | None = None,
               on_frame: FrameListener | None = None,
               switches: dict[int, tuple[str, ...]] | None = None,
               measure: Measure | None = None) -> tuple[dict, dict | None]:
    """One pass over ``seq`` with the current networks (learning when ``learner`` has started
    modules, or as ``switches`` start and stop them); returns the run and ``measure``'s metrics
    of it (None without ``measure``). ``wrap_frontend`` and ``bias_source`` (with
    ``bias_in_ba``) replace the predictors' outputs: the ceilings. ``on_frame`` listens to
    every tracked frame."""
    frontend = LearnedFrontend(net=pred.net, device=pred.device)
    if pred.refiner is not None:
        frontend = RefinedFrontend(frontend, pred.refiner)
    if wrap_frontend is not None:
        frontend = wrap_frontend(frontend)
    tracking = dataclasses.replace(cfg.vio.tracking, seed=cfg.seed if seed is None else seed)
    if cfg.mode == "vo":
        vo = dataclasses.replace(tracking, max_keyframe_gap=VoConfig.max_keyframe_gap)
        result = run_visual_odometry(seq, frontend, vo, cfg.max_frames, progress=progress,
                                     record_edges=True, learning=learner, switches=switches,
                                     on_frame=on_frame)
    else:
        vcfg = dataclasses.replace(cfg.vio, tracking=tracking,
                                   imu_bias="learned" if bias_in_ba else "random-walk")
        result = run_visual_inertial(seq, frontend, vcfg, cfg.max_frames, progress=progress,
                                     record_edges=True,
                                     bias_net=pred.bias_net if bias_in_ba else None,
                                     learning=learner, bias_source=bias_source,
                                     switches=switches, on_frame=on_frame, device=pred.device)
    if isinstance(frontend, RefinedFrontend):
        result["refiner_alpha"] = (float(np.mean(frontend.alpha_mean)) if frontend.alpha_mean
                                   else None)
    return result, None if measure is None else measure(result, seq)


def kill_point(epoch: int) -> FrameListener | None:
    """Fault injection for the kill-and-resume test: with ``AVIO_KILL_AT=E:F`` in the
    environment, the process sends itself SIGKILL once frame F of learning epoch E is tracked,
    as ``kill -9`` would (no cleanup, no flush), so the kill lands inside that epoch whatever
    the machine's speed. None (no listener) otherwise."""
    spec = os.environ.get(KILL_AT_ENV)
    if not spec:
        return None
    try:
        at_epoch, at_frame = (int(x) for x in spec.split(":"))
    except ValueError:
        raise ConfigError(f"{KILL_AT_ENV}={spec!r}: expected EPOCH:FRAME") from None
    if epoch != at_epoch:
        return None

    def kill(i: int, _tracker: object) -> None:
        if i >= at_frame:
            os.kill(os.getpid(), signal.SIGKILL)

    return kill


def log_row(epoch: int, name: str, role: str, result: dict, metrics: dict | None,
         stats: dict | None, bias_in_ba: bool, imu_lr: float | None) -> dict:
    """One ``adapt_log.csv`` row."""
    m = metrics or {}
    epi = (m.get("epipolar") or {}).get("median_px")
    stats = stats or {}
    return {"epoch": epoch, "sequence": name, "role": role,
            "ate_se3_m": m.get("ate_se3", {}).get("rmse"),
            "ate_sim3_m": m.get("ate_sim3", {}).get("rmse"),
            "visual_loss": stats.get("visual_loss"), "imu_loss": stats.get("imu_loss"),
            "epipolar_median_px": epi, "visual_steps": stats.get("visual_steps", 0),
            "imu_steps": stats.get("imu_steps", 0), "skipped_steps": stats.get("skipped_steps", 0),
            "rollbacks": stats.get("rollbacks", 0), "bias_in_ba": bias_in_ba, "imu_lr": imu_lr,
            "fps": result["frames"] / result["wall_s"], "wall_s": result["wall_s"],
            "refiner_alpha": result.get("refiner_alpha")}


def write_log(path: Path, rows: list[dict]) -> None:
    """``adapt_log.csv`` (atomic): one row per epoch and sequence."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in LOG_COLUMNS})
    atomic_write_text(path, buf.getvalue())


class _Board:
    """TensorBoard scalars (``out/tensorboard``); a resumed run purges steps after its
    checkpoint so curves do not double back."""

    def __init__(self, folder: Path, purge_step: int | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(folder), purge_step=purge_step)

    def epoch(self, row: dict) -> None:
        tag = f"{row['role']}/{row['sequence']}"
        for key in ("ate_se3_m", "ate_sim3_m", "visual_loss", "imu_loss", "epipolar_median_px",
                    "rollbacks", "imu_lr"):
            v = row.get(key)
            if v is not None and np.isfinite(float(v)):
                self.writer.add_scalar(f"{tag}/{key}", float(v), row["epoch"])
        self.writer.flush()

    def losses(self, epoch: int, stats: object, frames: int) -> None:
        for name in ("visual_losses", "imu_losses"):
            for k, v in enumerate(getattr(stats, name)):
                self.writer.add_scalar(f"loss/{name[:-7]}", v, epoch * frames + k)

    def close(self) -> None:
        self.writer.close()


def _config_fingerprint(cfg: AdaptConfig, data: Path) -> dict:
    """What a resumed run must share with the checkpoint (everything but the epoch count)."""
    d = config_to_dict(dataclasses.replace(cfg, epochs=0))
    return {"config": d, "data": data.name}


def _save_weights(out: Path, pred: Predictors, cfg: AdaptConfig, epoch: int, data: Path,
                  rows: list[dict]) -> None:
    """The adapted front end (safetensors, lineage in its metadata) and bias network."""
    phases = list(pred.frontend_meta.get("phases") or [{"name": pred.frontend_meta.get(
        "phase_name", "pre-training")}])
    last = next((r for r in reversed(rows) if r["role"] == "adapt"), None)
    phase = {"name": "online-adaptation", "sequence": data.name, "epochs": epoch,
             "modules": list(cfg.modules), "mode": cfg.mode,
             "schedule": config_to_dict(cfg.schedule),
             "final": {k: last[k] for k in ("ate_se3_m", "ate_sim3_m")} if last else None}
    info = {**{k: v for k, v in pred.frontend_meta.items() if k not in ("format", "config")},
            "phase_name": "online-adaptation", "phases": [*phases, phase],
            "init_weights": pred.frontend_source.name}
    export_weights(pred.net, out / FRONTEND_FILE, info)
    pred.bias_net.save(out / BIAS_FILE)
    if pred.refiner is not None:
        pred.refiner.save(out / REFINER_FILE)
    else:  # the gate kept nothing (yet): no refiner belongs to the adapted system
        for stale in (out / REFINER_FILE, Path(f"{out / REFINER_FILE}.json")):
            stale.unlink(missing_ok=True)


def make_learner(pred: Predictors, cfg: AdaptConfig, noise: object) -> OnlineLearner:
    """The learner of ``cfg.modules``: the visual module is the refiner (created, nearly
    closed, when ``pred`` has none) with ``visual_params: refiner``, else the network's
    correspondence predictor; the IMU module is the bias GRU."""
    visual = None
    if "visual" in cfg.modules:
        if cfg.schedule.visual_params == "refiner":
            if pred.refiner is None:
                pred.refiner = PhotometricRefiner()
            visual = pred.refiner
        else:
            visual = pred.net.update
    return OnlineLearner(visual, pred.bias_net if "imu" in cfg.modules else None, noise,
                         cfg.schedule, seed=cfg.seed)


@dataclass
class GateState:
    """The safety gate's memory: the criterion of the kept state and that state (the
    learner's :meth:`~OnlineLearner.state_dict`; None until the pre-trained pass set it)."""

    criterion: float = float("nan")
    kept: dict | None = None
    kept_bias_in_ba: bool = False  # the bias model of the kept state (the pre-trained: RW)
    initial: dict | None = None  # the learner before any learning: what a rollback restores
    # while nothing was kept


def kept_predictors(pred: Predictors, cfg: AdaptConfig, gate: GateState) -> Predictors:
    """What the adaptation has to show: ``pred`` itself, or, while the gate has kept nothing,
    the pre-trained system (without the refiner, which is then untrained)."""
    if cfg.gate.enabled and gate.kept is None:
        return dataclasses.replace(pred, refiner=None)
    return pred


def kept_bias_model(bias_in_ba: bool, cfg: AdaptConfig, gate: GateState) -> bool:
    """Whether the adapted system's BA uses the learned bias: the epoch's schedule, or with
    the gate on the model of the state it kept (random walk while it kept nothing)."""
    return gate.kept_bias_in_ba if cfg.gate.enabled else bias_in_ba


def apply_gate(learner: OnlineLearner, gate: GateState, criterion: float, margin: float,
               bias_in_ba: bool = False) -> GateDecision:
    """Keep the learner's current state when ``criterion`` beats the kept one's by
    ``margin`` (it becomes the kept state); otherwise roll the learner back to the kept
    state (the state before any learning while nothing was kept). ``bias_in_ba``: the bias
    model the candidate ran with, which a kept state keeps."""
    decision = GateDecision.of(criterion, gate.criterion, margin)
    if decision.keep:
        gate.criterion, gate.kept = criterion, copy.deepcopy(learner.state_dict())
        gate.kept_bias_in_ba = bias_in_ba
    else:
        learner.load_state_dict(gate.kept if gate.kept is not None else gate.initial)
    return decision


def frames_tracked(seq: Sequence, cfg: AdaptConfig) -> int:
    """How many frames of ``seq`` a pass tracks (``cfg.max_frames`` at most)."""
    return len(seq) if cfg.max_frames is None else min(len(seq), cfg.max_frames)


def gate_criterion(seq: Sequence, result: dict, collector: MapCollector, cfg: AdaptConfig
                   ) -> float:
    """The gate's criterion of a frozen pass: the mean far-view error (px,
    :func:`avio.learning.gate.far_view_error`) of the map points of the held-out frames."""
    n = frames_tracked(seq, cfg)
    images: dict[int, np.ndarray] = {}

    def image_of(i: int) -> np.ndarray:
        if i not in images:
            images[i] = local_contrast(seq.image(i))
        return images[i]

    collector.finish()
    err = far_view_error(collector.points(), result["t_ns"], result["p_wb"], result["R_wb"],
                         seq.T_bc, seq.camera.K, image_of, held_out(n, cfg.gate))
    return err["mean_px"]


REPLAY_EDGES_PER_CLIP = 4000  # refiner replay edges kept of each clip (a random subset)


def replay_buffer(pred: Predictors, cfg: AdaptConfig, progress: bool = False
                  ) -> ReplayBuffer | None:
    """The replay buffer of the pre-training clips (rendered once into the cache) when the
    schedule replays (``replay_weight`` > 0): the refiner's edges of a frozen pass of the
    pre-trained network over each clip, and the bias GRU's intervals; None otherwise."""
    sched = cfg.schedule
    if sched.replay_weight <= 0:
        return None
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    edges, intervals = [], []
    frozen = dataclasses.replace(pred, refiner=None)
    clip_cfg = dataclasses.replace(cfg, mode="vio")
    for path in ensure_replay_clips(progress):
        with open_sequence(path) as seq:
            if "visual" in cfg.modules and pred.refiner is not None:
                r = refiner_samples(seq, lambda wrap, seq=seq: track_once(
                    seq, frozen, clip_cfg, False, None, wrap_frontend=wrap), pred.refiner)
                edges.append(r.subset(rng.permutation(len(r))[:REPLAY_EDGES_PER_CLIP]))
            if "imu" in cfg.modules:
                intervals.append(bias_samples(seq))
    bias = None
    if intervals:
        bias = BiasSamples(*(torch.cat([getattr(b, f.name) for b in intervals])
                             for f in dataclasses.fields(BiasSamples)))
    buf = ReplayBuffer(RefinerSamples.cat(edges) if edges else None, bias,
                       batch=sched.replay_batch, seed=cfg.seed,
                       sigma_acc=cfg.vio.bias_prior_sigma_acc,
                       sigma_gyro=cfg.vio.bias_prior_sigma_gyro)
    log.info("replay buffer: %d refiner edges, %d bias intervals (%.0f s)",
             0 if buf.refiner is None else len(buf.refiner),
             0 if buf.bias is None else len(buf.bias), time.perf_counter() - t0)
    return buf


def teacher_recorder(cfg: AdaptConfig) -> WindowRecorder | None:
    """A recorder of the pass when the schedule learns from the smoothing teacher."""
    return WindowRecorder() if cfg.schedule.teacher == "smoother" else None


def hand_teacher(learner: OnlineLearner, recorder: WindowRecorder | None) -> dict:
    """Smooth the recorded pass and make it ``learner``'s teacher; the log fields (none
    without a recorder; a pass that cannot be smoothed leaves the previous teacher)."""
    if recorder is None:
        return {}
    t0 = time.perf_counter()
    try:
        teacher, res = SmoothingTeacher.from_recorder(recorder)
    except AvioError as exc:
        log.warning("the pass could not be smoothed (%s); the teacher stays as it was", exc)
        return {}
    learner.teacher = teacher
    return {"teacher_keyframes": len(teacher), "teacher_cost_ratio":
            res.cost_after / res.cost_before if res.cost_before > 0 else None,
            "teacher_s": time.perf_counter() - t0}


def _gated_pass(seq: Sequence, pred: Predictors, cfg: AdaptConfig, bias_in_ba: bool,
                progress: bool, measure: Measure | None,
                recorder: WindowRecorder | None = None) -> tuple[dict, dict | None, float]:
    """A frozen pass with the current weights and its gate criterion (recorded by
    ``recorder`` when given)."""
    collector = MapCollector()
    result, metrics = track_once(seq, pred, cfg, bias_in_ba, None, progress=progress,
                                 on_frame=combine_listeners(collector.on_frame,
                                                    recorder and recorder.on_frame),
                                 measure=measure)
    return result, metrics, gate_criterion(seq, result, collector, cfg)


def replay(data: str | Path, evals: list[str | Path], cfg: AdaptConfig, out: str | Path,
           weights: str | Path | None = None, bias_weights: str | Path | None = None,
           resume: bool = False, progress: bool = True, calib: str | Path | None = None,
           topics: Mapping[str, str | None] | None = None,
           measure: Measure | None = None, device: str = "cpu") -> list[dict]:
    """Adapt on ``data`` for ``cfg.epochs`` epochs, tracking ``evals`` (never learned on) with
    the kept weights after each; returns the log rows. See the module docstring for what is
    written to ``out``. ``calib`` and ``topics`` (``open_sequence``'s ``image_topic``,
    ``imu_topic``, ``gt_topic``) are for ROS bags; ``measure`` fills the rows' metrics;
    ``device``: where the networks learn (the checkpoint loads on any device)."""
    data, out = Path(data), Path(out)
    open_kw = {"calib": calib, **(topics or {})}
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT_FILE
    fingerprint = _config_fingerprint(cfg, data)
    state = None
    if resume and ckpt_path.is_file():
        state = load_checkpoint(ckpt_path)
        if state.get("fingerprint") != fingerprint:
            raise ConfigError(f"{ckpt_path}: was written by another configuration or sequence; "
                              f"resume with the same options, or use another --out")
    pred = load_predictors(weights, bias_weights, device=device)
    with open_sequence(data, **open_kw) as seq:
        noise = imu_params_of(seq)
    learner = make_learner(pred, cfg, noise)
    learner.replay = replay_buffer(pred, cfg, progress)
    gate = GateState(initial=copy.deepcopy(learner.state_dict()))
    rows: list[dict] = []
    done = -1
    if state is not None:
        learner.load_state_dict(state["learner"])
        rows, done = state["rows"], int(state["epoch"])
        gate = GateState(**(state.get("gate") or {"initial": gate.initial}))
        learner.teacher = state.get("teacher")
        log.info("resuming after epoch %d from %s", done, ckpt_path)
    board = _Board(out / "tensorboard", purge_step=None if state is None else done + 1)
    try:
        for epoch in range(done + 1, cfg.epochs + 1):
            rows += _epoch(epoch, data, evals, cfg, pred, learner, out, board, progress, open_kw,
                           gate, measure)
            try:  # each file atomic: a failed write (disk full) leaves the previous one
                _save_weights(out, kept_predictors(pred, cfg, gate), cfg, epoch, data, rows)
                write_log(out / "adapt_log.csv", rows)
                save_checkpoint(ckpt_path, {"epoch": epoch, "rows": rows,
                                            "fingerprint": fingerprint,
                                            "learner": learner.state_dict(),
                                            "gate": dataclasses.asdict(gate),
                                            "teacher": learner.teacher})
            except OSError as exc:
                why = exc.strerror or str(exc)
                raise DataError(out, f"cannot write epoch {epoch}'s results ({why}); the "
                                     f"previous epoch's files are intact") from None
    finally:
        board.close()
    return rows


def _epoch(epoch: int, data: Path, evals: list[str | Path], cfg: AdaptConfig, pred: Predictors,
           learner: OnlineLearner, out: Path, board: _Board, progress: bool,
           open_kw: Mapping[str, Any], gate: GateState, measure: Measure | None
           ) -> list[dict]:
    """Epoch 0: the pre-trained system, no learning; later: one learning pass (learning off in
    the gate's held-out frames), then, with the gate on, a frozen pass of the candidate whose
    criterion decides whether it is kept or rolled back; then the evaluation sequences when
    due, with the kept weights. Returns the epoch's log rows."""
    rows = []
    bias_in_ba = _bias_in_ba(cfg, epoch)
    imu_lr = None
    extra: dict = {}
    t0 = time.perf_counter()
    with open_sequence(data, **open_kw) as seq:
        recorder = teacher_recorder(cfg)
        if epoch == 0:  # the pre-trained system: without the refiner, which is not trained
            before = dataclasses.replace(pred, refiner=None)
            if cfg.gate.enabled:
                result, metrics, crit = _gated_pass(seq, before, cfg, bias_in_ba, progress,
                                                    measure, recorder)
                gate.criterion, gate.kept = crit, None
                extra = {"gate_criterion_px": crit, "gate_kept_px": crit}
            else:
                result, metrics = track_once(seq, before, cfg, bias_in_ba, None,
                                             progress=progress, measure=measure,
                                             on_frame=recorder and recorder.on_frame)
            extra |= hand_teacher(learner, recorder)
            stats = None
        else:
            if "imu" in cfg.modules:
                imu_lr = cfg.schedule.imu_lr_trusted if bias_in_ba else cfg.schedule.imu_lr
                learner.set_imu_lr(imu_lr)
            n = frames_tracked(seq, cfg)
            switches = None
            if cfg.gate.enabled:
                switches = learning_switches(held_out(n, cfg.gate), cfg.modules)
            else:
                learner.start(cfg.modules)
            # without the gate, the learning pass itself teaches the next epoch
            learn_rec = None if cfg.gate.enabled else recorder
            # each epoch its own patch choice: an epoch the gate rolled back is not replayed
            # exactly the same
            result, metrics = track_once(seq, pred, cfg, bias_in_ba, learner, progress=progress,
                                         on_frame=combine_listeners(kill_point(epoch), learn_rec
                                                            and learn_rec.on_frame),
                                         switches=switches, seed=cfg.seed + epoch - 1,
                                         measure=measure)
            learner.stop()
            done = learner.reset_stats()
            board.losses(epoch, done, result["frames"])
            stats = done.summary()
            if cfg.gate.enabled:
                extra = _gate_step(seq, pred, cfg, bias_in_ba, learner, gate, progress,
                                   measure, recorder)
            else:
                extra = hand_teacher(learner, learn_rec)
        write_tum(out / "trajectories" / f"epoch{epoch:03d}.txt", result["t_ns"],
                  result["p_wb"], result["R_wb"])
    rows.append(log_row(epoch, data.name, "adapt", result, metrics, stats,
                     bias_in_ba, imu_lr) | extra)
    if evals and (epoch % cfg.eval_every == 0 or epoch == cfg.epochs):
        for ev in evals:
            with open_sequence(ev, **open_kw) as seq:
                result, metrics = track_once(seq, kept_predictors(pred, cfg, gate), cfg,
                                             kept_bias_model(bias_in_ba, cfg, gate), None,
                                             progress=progress, measure=measure)
            rows.append(log_row(epoch, Path(ev).name, "eval", result, metrics, None,
                             kept_bias_model(bias_in_ba, cfg, gate), None))
    for r in rows:
        board.epoch(r)
        log.info("epoch %d %s (%s): ATE SE(3) %s m, Sim(3) %s m, %.0f s", epoch, r["sequence"],
                 r["role"], fmt_metric(r["ate_se3_m"]), fmt_metric(r["ate_sim3_m"]),
                 time.perf_counter() - t0)
    return rows


def judge_learned(seq: Sequence, before: Predictors, after: Predictors, cfg: AdaptConfig,
                  bias_in_ba: bool, progress: bool = False) -> dict:
    """The safety gate of one learning pass that cannot be replayed with the candidate
    mid-way (``run_sequence.py --learn``): frozen passes of the system ``before`` learning and
    ``after`` it, and whether ``after`` beats it on the held-out frames by the gate's margin
    (what the run may export). Returns the criteria, the decision and the passes' time."""
    t0 = time.perf_counter()
    crit = {}
    for name, pred in (("before", before), ("after", after)):
        crit[name] = _gated_pass(seq, pred, cfg, bias_in_ba, progress, None)[2]
    decision = GateDecision.of(crit["after"], crit["before"], cfg.gate.margin)
    log.info("gate: learned %.3f px against pre-trained %.3f px: %s", crit["after"],
             crit["before"], "kept" if decision.keep else "not kept")
    return {"criterion_before_px": crit["before"], "criterion_after_px": crit["after"],
            "keep": decision.keep, "gate_s": time.perf_counter() - t0}


def _gate_step(seq: Sequence, pred: Predictors, cfg: AdaptConfig, bias_in_ba: bool,
               learner: OnlineLearner, gate: GateState, progress: bool,
               measure: Measure | None, recorder: WindowRecorder | None = None) -> dict:
    """The safety gate after a learning pass: the candidate's frozen criterion against the
    kept state's; keeps the candidate or rolls the learner back. A kept candidate's pass,
    recorded by ``recorder``, becomes the teacher; a rolled-back one's is discarded. Returns
    the log fields."""
    t0 = time.perf_counter()
    result, metrics, crit = _gated_pass(seq, pred, cfg, bias_in_ba, progress, measure,
                                        recorder)
    decision = apply_gate(learner, gate, crit, cfg.gate.margin, bias_in_ba)
    log.info("gate: candidate %.3f px against kept %.3f px: %s", crit, decision.kept,
             "kept" if decision.keep else "rolled back")
    out = {"gate_criterion_px": crit, "gate_kept_px": gate.criterion,
           "gate_keep": decision.keep,
           "gate_candidate_ate_se3_m": (metrics or {}).get("ate_se3", {}).get("rmse"),
           "gate_s": time.perf_counter() - t0,
           "refiner_alpha": result.get("refiner_alpha")}
    return out | (hand_teacher(learner, recorder) if decision.keep else {})


def fmt_metric(x: float | None) -> str:
    """A metric for the log lines: four decimals, "-" when there is none."""
    return "-" if x is None else f"{x:.4f}"
