"""Online continual learning over epochs (paper Sec. 4.2): replay a sequence, learn while
tracking, log, checkpoint, resume; and the Table 3 ablation of the adapted predictors.

One epoch = one tracked pass over the adaptation sequence with learning on. Epoch 0 is the
pre-trained system tracked without learning (the "before"). After every epoch: a row per
sequence in ``adapt_log.csv``, the adapted weights, the trajectory, TensorBoard scalars and
``checkpoint.pt`` (both predictors, their optimisers, the log), all written atomically, so
``resume`` continues after a crash or kill -9 losing at most the epoch in progress.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import os
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avio.config_io import config_to_dict
from avio.data.sequence import Sequence, open_sequence
from avio.errors import ConfigError, DataError
from avio.eval.epipolar import pair_epipolar
from avio.eval.odometry import evaluate_run, save_trajectory
from avio.eval.trajectory import Trajectory, read_tum
from avio.frontend.edges import Frontend
from avio.frontend.learned import LearnedFrontend, default_edge_reuse_px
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
from avio.learning.online import MODULES, LearningConfig, OnlineLearner, learning_preset
from avio.vio.run import (
    FrameListener,
    imu_params_of,
    run_visual_inertial,
    run_visual_odometry,
)
from avio.vio.visual_inertial import BiasSource, VioConfig
from avio.vio.visual_odometry import VoConfig

log = logging.getLogger(__name__)

MODES = ("vio", "vo")
LOG_COLUMNS = ("epoch", "sequence", "role", "ate_se3_m", "ate_sim3_m", "visual_loss",
               "imu_loss", "epipolar_median_px", "visual_steps", "imu_steps", "skipped_steps",
               "rollbacks", "bias_in_ba", "imu_lr", "fps", "wall_s")
FRONTEND_FILE = "frontend_adapted.safetensors"
BIAS_FILE = "bias_adapted.safetensors"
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


def load_predictors(weights: str | Path | None, bias_weights: str | Path | None) -> Predictors:
    """The front end (shipped weights by default) and the bias network (untrained: it returns
    the previous bias, i.e. random walk, until it learns)."""
    from avio.learning.checkpoint import default_weights_path

    src = Path(weights) if weights else default_weights_path()
    bias = BiasNet.load(bias_weights) if bias_weights else BiasNet()
    return Predictors(load_frontend(src), bias, src, read_metadata(src))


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
               on_frame: FrameListener | None = None) -> tuple[dict, dict | None]:
    """One pass over ``seq`` with the current networks (learning when ``learner`` has started
    modules); returns the run and its metrics (None without ground truth). ``wrap_frontend``
    and ``bias_source`` (with ``bias_in_ba``) replace the predictors' outputs: the ceilings.
    ``on_frame`` listens to every tracked frame."""
    frontend = LearnedFrontend(net=pred.net, edge_reuse_px=default_edge_reuse_px(cfg.mode))
    if wrap_frontend is not None:
        frontend = wrap_frontend(frontend)
    tracking = dataclasses.replace(cfg.vio.tracking, seed=cfg.seed if seed is None else seed)
    if cfg.mode == "vo":
        vo = dataclasses.replace(tracking, max_keyframe_gap=VoConfig.max_keyframe_gap)
        result = run_visual_odometry(seq, frontend, vo, cfg.max_frames, progress=progress,
                                     record_edges=True, learning=learner, on_frame=on_frame)
    else:
        vcfg = dataclasses.replace(cfg.vio, tracking=tracking,
                                   imu_bias="learned" if bias_in_ba else "random-walk")
        result = run_visual_inertial(seq, frontend, vcfg, cfg.max_frames, progress=progress,
                                     record_edges=True,
                                     bias_net=pred.bias_net if bias_in_ba else None,
                                     learning=learner, bias_source=bias_source,
                                     on_frame=on_frame)
    return result, evaluate_run(result, seq)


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


def _row(epoch: int, name: str, role: str, result: dict, metrics: dict | None,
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
            "fps": result["frames"] / result["wall_s"], "wall_s": result["wall_s"]}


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


def adapt(data: str | Path, evals: list[str | Path], cfg: AdaptConfig, out: str | Path,
          weights: str | Path | None = None, bias_weights: str | Path | None = None,
          resume: bool = False, progress: bool = True, calib: str | Path | None = None,
          topics: Mapping[str, str | None] | None = None) -> list[dict]:
    """Adapt on ``data`` for ``cfg.epochs`` epochs, evaluating ``evals`` (never learned on);
    returns the log rows. See the module docstring for what is written to ``out``. ``calib``
    and ``topics`` (``open_sequence``'s ``image_topic``, ``imu_topic``, ``gt_topic``) are for
    ROS bags."""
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
    pred = load_predictors(weights, bias_weights)
    with open_sequence(data, **open_kw) as seq:
        noise = imu_params_of(seq)
    learner = OnlineLearner(pred.net.update if "visual" in cfg.modules else None,
                            pred.bias_net if "imu" in cfg.modules else None, noise, cfg.schedule,
                            seed=cfg.seed)
    rows: list[dict] = []
    done = -1
    if state is not None:
        learner.load_state_dict(state["learner"])
        rows, done = state["rows"], int(state["epoch"])
        log.info("resuming after epoch %d from %s", done, ckpt_path)
    board = _Board(out / "tensorboard", purge_step=None if state is None else done + 1)
    try:
        for epoch in range(done + 1, cfg.epochs + 1):
            rows += _epoch(epoch, data, evals, cfg, pred, learner, out, board, progress, open_kw)
            try:  # each file atomic: a failed write (disk full) leaves the previous one
                _save_weights(out, pred, cfg, epoch, data, rows)
                write_log(out / "adapt_log.csv", rows)
                save_checkpoint(ckpt_path, {"epoch": epoch, "rows": rows,
                                            "fingerprint": fingerprint,
                                            "learner": learner.state_dict()})
            except OSError as exc:
                why = exc.strerror or str(exc)
                raise DataError(out, f"cannot write epoch {epoch}'s results ({why}); the "
                                     f"previous epoch's files are intact") from None
    finally:
        board.close()
    plot_adaptation(out, rows, data, open_kw)
    return rows


def _epoch(epoch: int, data: Path, evals: list[str | Path], cfg: AdaptConfig, pred: Predictors,
           learner: OnlineLearner, out: Path, board: _Board, progress: bool,
           open_kw: Mapping[str, Any]) -> list[dict]:
    """Epoch 0: the pre-trained system, no learning; later: one learning pass; then the
    evaluation sequences when due. Returns the epoch's log rows."""
    rows = []
    bias_in_ba = _bias_in_ba(cfg, epoch)
    imu_lr = None
    t0 = time.perf_counter()
    with open_sequence(data, **open_kw) as seq:
        if epoch == 0:
            result, metrics = track_once(seq, pred, cfg, bias_in_ba, None, progress=progress)
            stats = None
        else:
            if "imu" in cfg.modules:
                imu_lr = cfg.schedule.imu_lr_trusted if bias_in_ba else cfg.schedule.imu_lr
                learner.set_imu_lr(imu_lr)
            learner.start(cfg.modules)
            result, metrics = track_once(seq, pred, cfg, bias_in_ba, learner, progress=progress,
                                         on_frame=kill_point(epoch))
            learner.stop()
            done = learner.reset_stats()
            board.losses(epoch, done, result["frames"])
            stats = done.summary()
        save_trajectory(result, out / "trajectories" / f"epoch{epoch:03d}.txt")
    rows.append(_row(epoch, data.name, "adapt", result, metrics, stats,
                     bias_in_ba, imu_lr))
    if evals and (epoch % cfg.eval_every == 0 or epoch == cfg.epochs):
        for ev in evals:
            with open_sequence(ev, **open_kw) as seq:
                result, metrics = track_once(seq, pred, cfg, bias_in_ba, None, progress=progress)
            rows.append(_row(epoch, Path(ev).name, "eval", result, metrics, None, bias_in_ba,
                             None))
    for r in rows:
        board.epoch(r)
        log.info("epoch %d %s (%s): ATE SE(3) %s m, Sim(3) %s m, %.0f s", epoch, r["sequence"],
                 r["role"], _fmt(r["ate_se3_m"]), _fmt(r["ate_sim3_m"]),
                 time.perf_counter() - t0)
    return rows


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def plot_adaptation(out: Path, rows: list[dict], data: Path,
                    open_kw: Mapping[str, Any] | None = None) -> None:
    """``ate_over_epochs.png`` (the paper's Fig. 4) and ``trajectory_before_after.png``
    (Fig. 5: epoch 0 and the last epoch's trajectories against ground truth)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from avio.io_utils import atomic_write_with

    fig = Figure(figsize=(7, 4))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    key = "ate_sim3_m" if rows and all(r["ate_se3_m"] is None for r in rows) else "ate_se3_m"
    for (name, role) in dict.fromkeys((r["sequence"], r["role"]) for r in rows):
        sel = [r for r in rows if r["sequence"] == name and r["role"] == role
               and r[key] is not None]
        ax.plot([r["epoch"] for r in sel], [r[key] for r in sel], "o-",
                label=f"{name} ({role})")
    ax.set(xlabel="epoch", ylabel=f"ATE {key[4:8].upper()} RMSE [m]",
           title="online continual learning")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write_with(out / "ate_over_epochs.png", lambda t: fig.savefig(t, format="png",
                                                                          dpi=110))
    epochs = sorted({r["epoch"] for r in rows if r["role"] == "adapt"})
    if len(epochs) < 2:
        return
    with open_sequence(data, **(open_kw or {})) as seq:
        if seq.groundtruth is None:
            return
        gt = Trajectory.from_groundtruth(seq.groundtruth)
    from avio.eval.plot import plot_trajectories

    trajs = {f"epoch {e}": read_tum(out / "trajectories" / f"epoch{e:03d}.txt")
             for e in (epochs[0], epochs[-1])}
    plot_trajectories(out / "trajectory_before_after.png", trajs, gt,
                      "sim3" if key == "ate_sim3_m" else "se3",
                      f"{data.name}: before and after adaptation")


# ------------------------------------------------------------------------------ ablation
# (name, adapted visual predictor, bias model in the BA, mode). The bias models: "rw" random
# walk (CombinedImuFactor), "ad" the adapted GRU with the learned-bias prior, and "pt" the
# untrained GRU in that same learned mode (it predicts the previous VIBA bias): not in the
# paper's table, but it separates what learning buys from what the learned mode's factors do.
ABLATION = (("V_PT+I_RW", False, "rw", "vio"), ("V_AD+I_RW", True, "rw", "vio"),
            ("V_PT+I_AD", False, "ad", "vio"), ("V_AD+I_AD", True, "ad", "vio"),
            ("V_PT+I_PT", False, "pt", "vio"), ("V_AD+I_PT", True, "pt", "vio"),
            ("V_PT (VO)", False, "rw", "vo"), ("V_AD (VO)", True, "rw", "vo"))
BASELINE = {"vio": "V_PT+I_RW", "vo": "V_PT (VO)"}


def ablation(seqs: list[str | Path], out: str | Path, cfg: AdaptConfig, trials: int,
             weights: str | Path | None = None, progress: bool = False,
             calib: str | Path | None = None,
             topics: Mapping[str, str | None] | None = None) -> dict:
    """Table 3 on ``seqs``: the pre-trained (PT) and adapted (AD, read from ``out``) visual
    predictor and bias model in every combination, ``trials`` seeds each; medians and the
    improvement over V_PT+I_RW (VIO, SE(3) ATE) and V_PT (visual only, Sim(3) ATE). Runs are
    kept in ``ablation.json`` as they finish, and a rerun skips those already there."""
    out = Path(out)
    open_kw = {"calib": calib, **(topics or {})}
    pt = load_predictors(weights, None)
    ad = load_predictors(out / FRONTEND_FILE,
                         out / BIAS_FILE if (out / BIAS_FILE).is_file() else None)
    path = out / "ablation.json"
    runs: list[dict] = []
    if path.is_file():
        runs = json.loads(path.read_text()).get("runs", [])
    have = {(r["sequence"], r["method"], r["trial"]) for r in runs}
    for s in seqs:
        name = Path(s).name
        for method, v_ad, bias, mode in ABLATION:
            for trial in range(trials):
                if (name, method, trial) in have:
                    continue
                pred = Predictors((ad if v_ad else pt).net,
                                  (ad if bias == "ad" else pt).bias_net, pt.frontend_source, {})
                run_cfg = dataclasses.replace(cfg, mode=mode, modules=("visual",))
                with open_sequence(s, **open_kw) as seq:
                    result, metrics = track_once(seq, pred, run_cfg, bias != "rw", None,
                                                 seed=trial, progress=progress)
                row = _row(0, name, mode, result, metrics, None, bias != "rw", None)
                runs.append({"sequence": name, "method": method, "trial": trial, "mode": mode,
                             **{k: row[k] for k in ("ate_se3_m", "ate_sim3_m",
                                                    "epipolar_median_px", "fps")}})
                log.info("ablation %s %s trial %d: SE(3) %s m, Sim(3) %s m", name, method,
                         trial, _fmt(row["ate_se3_m"]), _fmt(row["ate_sim3_m"]))
                _write_ablation(out, runs)
    pairs = {}
    for s in seqs:
        with open_sequence(s, **open_kw) as seq:
            if seq.groundtruth is not None:
                log.info("ablation %s: two-frame epipolar check of both visual predictors",
                         Path(s).name)
                pairs[Path(s).name] = {
                    v: pair_epipolar(seq, LearnedFrontend(net=pr.net, edge_reuse_px=0.0),
                                     max_frames=cfg.max_frames)
                    for v, pr in (("V_PT", pt), ("V_AD", ad))}
    return _write_ablation(out, runs, pairs)


def _pair_cell(gap: dict) -> str:
    """One gap of :func:`pair_epipolar` as a table cell: the epipolar median, and the full
    2-D median in brackets where the sequence has depth."""
    if not gap.get("matches_used"):
        return "-"
    full = gap.get("full", {})
    return f"{gap['median_px']:.2f}" + (f" ({full['median_px']:.2f})"
                                         if full.get("matches_used") else "")


def summarize_ablation(runs: list[dict]) -> dict:
    """Per sequence and method: median (and min, max) over trials of the ATE that judges it
    (SE(3) for VIO, Sim(3) for visual only) and of the epipolar median; improvement in % over
    the mode's baseline."""
    table: dict = {}
    for r in runs:
        table.setdefault(r["sequence"], {}).setdefault(r["method"], []).append(r)
    summary: dict = {}
    for seq, methods in table.items():
        summary[seq] = {}
        for method, rs in methods.items():
            key = "ate_se3_m" if rs[0]["mode"] == "vio" else "ate_sim3_m"
            vals = [r[key] for r in rs if r[key] is not None]
            epi = [r["epipolar_median_px"] for r in rs if r["epipolar_median_px"] is not None]
            summary[seq][method] = {
                "mode": rs[0]["mode"], "metric": key, "trials": len(rs),
                "median": float(np.median(vals)) if vals else None,
                "min": min(vals) if vals else None, "max": max(vals) if vals else None,
                "ate_sim3_median": float(np.median([r["ate_sim3_m"] for r in rs
                                                    if r["ate_sim3_m"] is not None] or [np.nan])),
                "epipolar_median_px": float(np.median(epi)) if epi else None}
        for entry in summary[seq].values():
            base = summary[seq].get(BASELINE[entry["mode"]], {}).get("median")
            entry["improvement_pct"] = (None if base in (None, 0) or entry["median"] is None
                                        else 100.0 * (base - entry["median"]) / base)
    return summary


def method_table(summary: dict, methods: list[str], detail: Callable[[dict], str]
                 ) -> list[str]:
    """Markdown table of :func:`summarize_ablation`'s ``summary``: a row per method with a
    result on some sequence, a column per sequence; each cell the median, its improvement
    over the mode's baseline, then ``detail(entry)``."""
    seqs = list(summary)
    lines = ["| method | " + " | ".join(seqs) + " |", "|---" * (len(seqs) + 1) + "|"]
    for method in methods:
        if not any(method in summary[s] for s in seqs):
            continue
        cells = []
        for s in seqs:
            e = summary[s].get(method)
            if e is None or e["median"] is None:
                cells.append("-")
                continue
            imp = "" if e["improvement_pct"] is None or method == BASELINE[e["mode"]] \
                else f" ({e['improvement_pct']:+.0f} %)"
            cells.append(f"{e['median']:.4f}{imp}{detail(e)}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def _write_ablation(out: Path, runs: list[dict], pairs: dict | None = None) -> dict:
    """``ablation.json`` (runs + summary, and with ``pairs`` the two-frame epipolar check of
    each visual predictor: {sequence: {V_PT|V_AD: :func:`pair_epipolar`}}) and ``ablation.md``,
    atomically."""
    summary = summarize_ablation(runs)
    doc = {"runs": runs, "summary": summary} | ({"pair_epipolar": pairs} if pairs else {})
    atomic_write_text(out / "ablation.json", json.dumps(doc, indent=2) + "\n")
    lines = method_table(summary, [m for m, *_ in ABLATION], lambda e: "" if
                         e["epipolar_median_px"] is None else
                         f", epi {e['epipolar_median_px']:.2f} px")
    note = ("Median over trials of the ATE RMSE in metres: SE(3)-aligned for the VIO rows, "
            "Sim(3) for the visual-only (VO) rows; in brackets the improvement over the "
            "pre-trained baseline of the same mode (V_PT+I_RW, V_PT (VO)); epi = median "
            "epipolar error of the matches the solver used.")
    atomic_write_text(out / "ablation.md", "\n".join(lines) + "\n\n" + note + "\n"
                      + _pairs_markdown(pairs or {}))
    return doc


def _pairs_markdown(pairs: dict) -> str:
    """The two-frame epipolar check as a table: median px per frame gap, each predictor."""
    if not pairs:
        return ""
    gaps = list(next(iter(next(iter(pairs.values())).values()))["gaps"])
    lines = ["", "| sequence | predictor | " + " | ".join(f"gap {g}" for g in gaps) + " |",
             "|---|---|" + "---|" * len(gaps)]
    for seq, by in pairs.items():
        for v, r in by.items():
            cells = [_pair_cell(g) for g in r["gaps"].values()]
            lines.append(f"| {seq} | {v} | " + " | ".join(cells) + " |")
    note = ("Two-frame check (`avio.eval.epipolar.pair_epipolar`): median epipolar error in px "
            "of each visual predictor's matches on frame pairs (i, i + gap), started at the "
            "source pixel rather than at a tracker's prediction, so that a predictor which "
            "echoes its start cannot score better. In brackets, on sequences with depth: the "
            "median full 2-D error, which also sees the error along the epipolar line.")
    return "\n".join(lines) + "\n\n" + note + "\n"
