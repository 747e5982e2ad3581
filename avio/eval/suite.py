"""Benchmark suite: methods x sequences x trials, each trial tracked in a fresh process.

``avio-bench --suite quick|full`` plans the runs (:func:`plan_suite`), runs each trial in its
own process (:class:`LocalScheduler`, or Ray tasks with :class:`RayScheduler`) so that speed
and peak memory are per run and a crash fails one row only, skips trials an earlier
``benchmark.json`` already holds (resume), and writes ``benchmark.json``, ``benchmark.md``
(Table-1 layout: a row per method, a column per sequence, the average) and ``ate_vs_fps.png``.
A peer row (``openvins``, :mod:`avio.eval.peers`) runs an outside system's binary instead of
avio; every row is also scored on the frames that every method of its sequence and seed
poses (:class:`CommonFrames`), so that a system that starts posing later gains nothing.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from avio.config_io import config_to_dict, portable_path, repo_root
from avio.data import open_sequence
from avio.data.default_sequence import cache_dir, ensure_default_sequence
from avio.data.pose_interp import nearest_rows
from avio.data.sequence import Sequence
from avio.data.synthetic import Knobs, generate_sequence
from avio.devices import resolve_device
from avio.errors import AvioError, ConfigError, EvaluationError
from avio.eval.metrics import ate, rpe
from avio.eval.odometry import evaluate_run, save_trajectory
from avio.eval.peers import find_openvins, peer_identity, run_openvins
from avio.eval.scheduling import LocalScheduler, RayScheduler, Scheduler
from avio.eval.trajectory import Trajectory, read_tum, write_tum
from avio.io_utils import atomic_write_text, atomic_write_with
from avio.threads import set_threads
from avio.vio.run import make_frontend, run_visual_inertial, run_visual_odometry
from avio.vio.visual_inertial import VioConfig
from avio.vio.visual_odometry import VoConfig

SUITES = ("quick", "full")
MH01 = "MH_01_easy_frames_100-699"
DEFAULT_NAME = "synthetic_default"
SCHEMA = 1  # of benchmark.json


# --------------------------------------------------------------------------- what runs


@dataclass(frozen=True)
class Method:
    """One row of the table: how a trial tracks (VIO rows are judged by SE(3) ATE, VO rows by
    Sim(3))."""

    name: str
    mode: Literal["vio", "vo"]
    frontend: Literal["learned", "klt"]
    backend: Literal["gtsam", "torch"] = "gtsam"  # vio only
    imu_bias: Literal["learned", "random-walk"] = "learned"  # vio only
    description: str = ""
    peer: Literal["openvins"] | None = None  # an outside system's binary, not avio

    @property
    def align(self) -> str:
        """The ATE the table shows for this method."""
        return "se3" if self.mode == "vio" else "sim3"


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("ours", "vio", "learned", description="learned front end, learned bias, GTSAM"),
    Method("ours-random-walk", "vio", "learned", imu_bias="random-walk",
           description="learned front end, random-walk bias (CombinedImuFactor), GTSAM"),
    Method("ours-torch", "vio", "learned", backend="torch",
           description="learned front end, learned bias, torch backend"),
    Method("classic", "vio", "klt", imu_bias="random-walk",
           description="KLT + GTSAM VIBA + random-walk bias"),
    Method("vo-learned", "vo", "learned", description="visual only, learned front end"),
    Method("vo-klt", "vo", "klt", description="visual only, KLT"),
    Method("openvins", "vio", "klt", imu_bias="random-walk", peer="openvins",
           description="OpenVINS monocular MSCKF (GPL-3.0), its binary run beside avio "
                       "(shared/peers); it poses only from its initialisation on"),
)}


@dataclass(frozen=True)
class SuiteSequence:
    """A column of the table: a sequence folder and where it came from."""

    name: str
    path: str
    source: Literal["synthetic", "held-out", "stress", "real", "user"]


@dataclass(frozen=True)
class SyntheticCase:
    """A synthetic sequence of the ``full`` suite, rendered once into the cache by its seed."""

    name: str
    role: Literal["held-out", "stress"]
    preset: str = "euroc_like"
    seconds: float = 10.0
    seed: int = 0
    knobs: Knobs = Knobs()

    def digest(self) -> str:
        """Short hash of everything that changes the bytes (its cache folder's suffix)."""
        spec = dataclasses.asdict(self)
        spec.pop("name")
        spec.pop("role")
        spec["knobs"] = self.knobs.to_dict()  # no burst knobs unless a burst: keys as before
        return hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:10]


_EVAL_TEX = "brick,chelsea,clock"  # textures never used in pre-training
# The held-out rows of the README's odometry table (scripts/make_pretrain_data.sh, 376x240).
_HELD_OUT = Knobs(width=376, height=240, texture_set=_EVAL_TEX, light_level=0.9,
                  light_change=0.2, aggressiveness=1.1)
SYNTHETIC_CASES: tuple[SyntheticCase, ...] = (
    SyntheticCase("euroc_like_room_s900", "held-out", "euroc_like", seed=900,
                  knobs=dataclasses.replace(_HELD_OUT, scene="room")),
    SyntheticCase("euroc_like_corridor_s901", "held-out", "euroc_like", seed=901,
                  knobs=dataclasses.replace(_HELD_OUT, scene="corridor")),
    SyntheticCase("tumvi_like_room_s902", "held-out", "tumvi_like", seed=902,
                  knobs=dataclasses.replace(_HELD_OUT, scene="room")),
    SyntheticCase("tumvi_like_corridor_s903", "held-out", "tumvi_like", seed=903,
                  knobs=dataclasses.replace(_HELD_OUT, scene="corridor")),
    SyntheticCase("stress_dark_light_change", "stress", seed=910,
                  knobs=Knobs(scene="room", texture_set=_EVAL_TEX, light_level=0.35,
                              light_change=0.5, light_period_s=4.0)),
    SyntheticCase("stress_fast_motion", "stress", seed=911,
                  knobs=Knobs(scene="hall", texture_set=_EVAL_TEX, aggressiveness=1.8,
                              exposure_ms=8.0)),
    SyntheticCase("stress_low_texture", "stress", seed=912,
                  knobs=Knobs(scene="room", texture_set=_EVAL_TEX, contrast=0.3)),
    SyntheticCase("stress_tumvi_like", "stress", "tumvi_like", seed=913,
                  knobs=Knobs(scene="corridor", texture_set=_EVAL_TEX)),
)


def ensure_synthetic(case: SyntheticCase, progress: bool = False) -> Path:
    """The case's folder in the cache (``$AVIO_CACHE/benchmark``), rendered unless complete."""
    path = cache_dir() / "benchmark" / f"{case.name}_{case.digest()}"
    if not (path / "mav0" / "synthetic.yaml").is_file():
        generate_sequence(path, case.preset, case.seconds, case.seed, overwrite=True,
                          progress=progress, **dataclasses.asdict(case.knobs))
    return path


def shared_data_dir() -> Path | None:
    """The offline real data (``$AVIO_SHARED_DATA``, else ``../shared/data`` beside the
    checkout); None when neither exists."""
    env = os.environ.get("AVIO_SHARED_DATA")
    root = repo_root()
    path = Path(env) if env else (root.parent / "shared" / "data" if root else None)
    return path if path is not None and path.is_dir() else None


def real_sequences(root: Path | None) -> tuple[list[SuiteSequence], list[str]]:
    """Every ASL folder with camera images and ground truth two levels under ``root``, and a
    note per group of folders left out."""
    if root is None:
        return [], ["no real data folder (../shared/data or $AVIO_SHARED_DATA): real rows skipped"]
    seqs, left_out = [], {}
    for mav0 in sorted(root.glob("*/*/mav0")):
        folder = mav0.parent
        if not (mav0 / "cam0" / "data.csv").is_file():
            left_out.setdefault((folder.parent.name, "no camera images"), []).append(folder.name)
        elif not (mav0 / "state_groundtruth_estimate0" / "data.csv").is_file():
            left_out.setdefault((folder.parent.name, "no ground truth"), []).append(folder.name)
        else:
            seqs.append(SuiteSequence(folder.name, str(folder), "real"))
    notes = [f"{group}/: {len(names)} folder(s) with {why} skipped ({', '.join(names)})"
             for (group, why), names in left_out.items()]
    return seqs, notes


def user_sequences(folders: Iterable[str]) -> list[SuiteSequence]:
    """The ``--data`` folders (ConfigError for one that is not a folder)."""
    out = []
    for f in folders:
        if not Path(f).is_dir():
            raise ConfigError(f"{f}: --data folder not found")
        out.append(SuiteSequence(Path(f).resolve().name, str(f), "user"))
    return out


def suite_sequences(suite: str, data: Iterable[str] = (), only: Iterable[str] | None = None,
                    progress: bool = True) -> tuple[list[SuiteSequence], list[str]]:
    """The sequences of ``suite`` plus the ``data`` folders (only those named in ``only``, if
    given), rendering synthetic ones not cached yet; and notes on what was skipped."""
    if suite not in SUITES:
        raise ConfigError(f"unknown suite {suite!r}; choose from {SUITES}")
    user = user_sequences(data)  # checked first: a typo fails before anything renders
    real, notes = real_sequences(shared_data_dir())
    if suite == "quick":
        notes = [] if any(s.name == MH01 for s in real) else [
            f"{MH01} not found in the real data folder: skipped"]
        real = [s for s in real if s.name == MH01]
    # (name, source, folder or a function that renders it)
    rows: list[tuple[str, str, str | Callable[[], Path]]] = [
        (DEFAULT_NAME, "synthetic", lambda: ensure_default_sequence(progress=progress)[0])]
    rows += [(s.name, s.source, s.path) for s in real]
    if suite == "full":
        rows += [(c.name, c.role, lambda c=c: ensure_synthetic(c, progress))
                 for c in SYNTHETIC_CASES]
    names = [r[0] for r in rows]
    for s in user:  # a user folder named like a suite row keeps its parent's name too
        name = s.name if s.name not in names else f"{Path(s.path).resolve().parent.name}/{s.name}"
        rows.append((name, s.source, s.path))
        names.append(name)
    if only is not None:
        bad = [n for n in only if n not in names]
        if bad:
            raise ConfigError(f"unknown sequence {bad[0]!r} in suite {suite}; choose from "
                              f"{', '.join(names)}")
        rows = [r for r in rows if r[0] in set(only)]
    seqs = []
    for name, source, where in rows:
        if callable(where):
            log(f"sequence {name}: rendering it unless cached")
            where = str(where())
        seqs.append(SuiteSequence(name, where, source))
    return seqs, notes


# --------------------------------------------------------------------------- one trial


@dataclass(frozen=True)
class Trial:
    """One run: a method on a sequence with one seed (the patch choice, ``VoConfig.seed``)."""

    method: str
    sequence: str
    path: str
    seed: int
    max_frames: int | None = None
    threads: int = 2
    device: str = "cpu"
    trajectory_dir: str | None = None  # where the TUM trajectory goes (not part of the key)
    peer: str | None = None  # a peer method's binary (not part of the key: its identity is)

    def tracking_config(self) -> VioConfig | VoConfig:
        """The tracker's config: the defaults with this trial's seed and method."""
        m = METHODS[self.method]
        if m.mode == "vo":  # visual only keeps VoConfig's unbounded keyframe gap
            return VoConfig(seed=self.seed)
        base = VioConfig(backend=m.backend, imu_bias=m.imu_bias)
        return dataclasses.replace(base, tracking=dataclasses.replace(base.tracking,
                                                                      seed=self.seed))

    def config(self) -> dict:
        """Everything that decides the run's result (besides method, sequence and seed)."""
        method = dataclasses.asdict(METHODS[self.method])
        common = {"path": portable_path(self.path), "max_frames": self.max_frames}
        if method.pop("peer") is not None:  # (popped when None: avio's digests as before)
            return {"method": {**method, "peer": METHODS[self.method].peer}, **common,
                    "peer": None if self.peer is None else peer_identity(self.peer)}
        return {"method": method, **common, "device": self.device, "threads": self.threads,
                "tracking": config_to_dict(self.tracking_config())}

    def key(self) -> dict:
        """What identifies a finished run in benchmark.json (resume)."""
        digest = hashlib.sha1(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()
        return {"method": self.method, "sequence": self.sequence, "seed": self.seed,
                "config_digest": digest[:12]}

    def label(self) -> str:
        return f"{self.method} x {self.sequence} seed {self.seed}"

    def trajectory_name(self) -> str:
        """The TUM file's name in ``trajectory_dir``."""
        return trajectory_name(self.method, self.sequence, self.seed)


def trajectory_name(method: str, sequence: str, seed: int) -> str:
    """The TUM file of a run in the suite's ``trajectories/`` folder."""
    return f"{method}_{sequence.replace('/', '_')}_seed{seed}.txt"


def check_device(device: str) -> None:
    """ConfigError unless the trackers can run on ``device`` here (cuda: only where torch sees
    a CUDA device; :func:`avio.devices.resolve_device`)."""
    resolve_device(device)


def run_trial(trial: Trial) -> dict:
    """Track and evaluate one trial in this process; the row of benchmark.json (peak memory
    is this process's, so call it in a fresh one: :class:`LocalScheduler`)."""
    check_device(trial.device)
    set_threads(trial.threads)
    m = METHODS[trial.method]
    if m.peer is not None:
        return run_peer_trial(trial)
    frontend = make_frontend(m.frontend, device=trial.device)
    config = trial.tracking_config()
    with open_sequence(trial.path) as seq:
        if m.mode == "vio":
            res = run_visual_inertial(seq, frontend, config, trial.max_frames, progress=False,
                                      device=trial.device)
        else:
            res = run_visual_odometry(seq, frontend, config, trial.max_frames, progress=False)
        row = {**trial.key(), "status": "ok", **_accuracy(res, seq, m.mode)}
    if trial.trajectory_dir is not None:
        path = Path(trial.trajectory_dir) / trial.trajectory_name()
        row["trajectory"] = portable_path(save_trajectory(res, path))
    timing = res["timing"]
    reinit = res.get("reinitialisations")
    row.update(
        frames=res["frames"], posed_frames=len(res["t_ns"]), wall_s=res["wall_s"],
        fps=res["frames"] / res["wall_s"],
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        reinitialisations=None if reinit is None else len(reinit),
        init=(res.get("init") or {}).get("kind") if m.mode == "vio" else None,
        stage_ms={k.removesuffix("_ms_per_frame"): v for k, v in timing.items()
                  if k.endswith("_ms_per_frame")},
        edges_per_round=timing.get("mean_edges_per_round"), pid=os.getpid())
    return row


def run_peer_trial(trial: Trial) -> dict:
    """Run a peer's binary on the trial's sequence (its config written from the sequence's
    calibration into the trial's own folder) and score its poses as avio's; peak memory and
    frames/s are the binary's own."""
    if trial.peer is None:
        raise ConfigError(f"{trial.method}: no peer binary given")
    stem = Path(trial.trajectory_name()).stem
    base = (Path(trial.trajectory_dir).parent if trial.trajectory_dir is not None
            else Path(tempfile.mkdtemp(prefix="avio-peer-")))
    work = base / "peers" / stem
    with open_sequence(trial.path) as seq:
        run = run_openvins(Path(trial.peer), Path(trial.path), seq.calibration, seq.T_bc,
                           seq.imu_noise, work, trial.max_frames)
        traj = run.trajectory
        res = {"t_ns": traj.t_ns, "p_wb": traj.p_wb, "R_wb": traj.R_wb}
        row = {**trial.key(), "status": "ok", **_accuracy(res, seq, "vio")}
    # every pose it writes is from its initialisation on
    row["ate_se3_from_init_m"] = row["ate_se3_m"]
    if trial.trajectory_dir is not None:
        path = Path(trial.trajectory_dir) / trial.trajectory_name()
        row["trajectory"] = portable_path(write_tum(path, traj.t_ns, traj.p_wb, traj.R_wb))
    row.update(frames=run.frames, posed_frames=len(traj), wall_s=run.wall_s, fps=run.fps,
               peak_rss_mb=run.peak_rss_mb, reinitialisations=None, init="openvins",
               init_after_s=run.init_after_s, stage_ms={}, edges_per_round=None,
               peer_log=portable_path(run.log), peer_config=portable_path(run.config),
               pid=os.getpid())
    return row


def _accuracy(res: dict, seq: Sequence, mode: str) -> dict:
    """ATE SE(3) / Sim(3) (and SE(3) from the initialisation on), scale and RPE over 1 m (None
    where there is no ground truth or the path is too short); an alignment that fails is
    reported, not raised."""
    out = {"ate_se3_m": None, "ate_sim3_m": None, "ate_se3_from_init_m": None, "scale": None,
           "rpe_1m_m": None, "path_m": None}
    try:
        ev = evaluate_run(res, seq)
    except EvaluationError as exc:  # e.g. Sim(3) of a still estimate: try each alignment
        return {**out, **_ate_each(res, seq), "evaluation_error": str(exc)}
    if ev is None:
        return out
    out.update(ate_se3_m=ev["ate_se3"]["rmse"], ate_sim3_m=ev["ate_sim3"]["rmse"],
               scale=ev["ate_sim3"]["scale"], path_m=ev["groundtruth_path_m"],
               ate_se3_from_init_m=ev.get("ate_se3_from_init", {}).get("rmse"))
    if "rpe_1m_sim3" in ev:  # the path is long enough for 1-m pairs
        out["rpe_1m_m"] = _finite(ev["rpe_1m_sim3"]["rmse"])
        if mode == "vio":  # metric: no scale fitted
            out["rpe_1m_m"] = _finite(_rpe_se3(res, seq))
    return out


def _ate_each(res: dict, seq: Sequence) -> dict:
    """SE(3) and Sim(3) ATE on their own, None for the one whose alignment fails."""
    gt = Trajectory.from_groundtruth(seq.groundtruth)
    out = {}
    for align in ("se3", "sim3"):
        try:
            out[f"ate_{align}_m"] = ate(res["t_ns"], res["p_wb"], res["R_wb"], gt,
                                        align=align)["rmse"]
        except EvaluationError:
            out[f"ate_{align}_m"] = None
    return out


def _rpe_se3(res: dict, seq: Sequence) -> float:
    try:
        gt = Trajectory.from_groundtruth(seq.groundtruth)
        return rpe(res["t_ns"], res["p_wb"], res["R_wb"], gt, delta=1.0, align="se3")["rmse"]
    except EvaluationError:
        return float("nan")


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# --------------------------------------------------------------------------- the suite


def log(text: str) -> None:
    """Progress on stderr."""
    print(text, file=sys.stderr, flush=True)


def plan_trials(methods: Iterable[str], sequences: Iterable[SuiteSequence], trials: int,
                max_frames: int | None = None, threads: int = 2, device: str = "cpu",
                trajectory_dir: str | None = None,
                peers: dict[str, str] | None = None) -> list[Trial]:
    """Every (method, sequence, seed) trial; seeds ``VoConfig.seed`` onwards; ``peers`` maps a
    peer method to its binary."""
    seeds = range(VoConfig.seed, VoConfig.seed + trials)
    peers = peers or {}
    return [Trial(m, s.name, s.path, seed, max_frames, threads, device, trajectory_dir,
                  peers.get(m)) for s in sequences for m in methods for seed in seeds]


def check_methods(names: Iterable[str]) -> list[str]:
    """The names, ConfigError for an unknown one."""
    names = list(names)
    bad = [n for n in names if n not in METHODS]
    if bad:
        raise ConfigError(f"unknown method {bad[0]!r}; choose from {', '.join(METHODS)}")
    return names


def load_previous(path: Path) -> list[dict]:
    """The runs of an earlier benchmark.json ([] when there is none; ConfigError when it is
    not one)."""
    if not path.is_file():
        return []
    try:
        runs = json.loads(path.read_text())["runs"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: not a benchmark.json to resume ({exc}); use another --out"
                          ) from None
    return [r for r in runs if isinstance(r, dict)]


def _key_of(row: dict) -> tuple:
    return tuple(row.get(k) for k in ("method", "sequence", "seed", "config_digest"))


def machine_info() -> dict:
    """What the timings depend on: CPUs, load, versions."""
    return {"cpus": os.cpu_count(), "load_avg": list(os.getloadavg()),
            "platform": platform.platform(), "python": platform.python_version(),
            "torch": torch.__version__, "cuda_available": torch.cuda.is_available()}


@dataclass(frozen=True)
class SuiteOptions:
    """One suite run: what ``avio-bench --suite`` was asked for."""

    suite: str
    out: str
    trials: int = 1
    data: tuple[str, ...] = ()
    methods: tuple[str, ...] = tuple(METHODS)
    sequences: tuple[str, ...] | None = None  # None: every sequence of the suite
    max_frames: int | None = None
    threads: int = 2
    device: str = "cpu"
    workers: int = 1  # local trials at a time
    ray: bool = False
    ray_address: str | None = None
    peer_openvins: str | None = None  # the OpenVINS driver (else $AVIO_PEER_OPENVINS)

    def __post_init__(self) -> None:
        if self.suite not in SUITES:
            raise ConfigError(f"unknown suite {self.suite!r}; choose from {SUITES}")
        check_methods(self.methods)
        check_device(self.device)
        if min(self.trials, self.threads, self.workers) < 1:
            raise ConfigError(f"--trials, --threads and --workers must be >= 1, got "
                              f"{self.trials}, {self.threads}, {self.workers}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"--max-frames must be >= 1, got {self.max_frames}")
        if self.ray_address is not None and not self.ray:
            raise ConfigError("--ray-address needs --ray")


def benchmark_suite(opts: SuiteOptions, scheduler: Scheduler | None = None) -> dict:
    """Plan, run (resuming) and report the suite of ``opts`` into ``opts.out``."""
    if scheduler is None:  # first: a missing ray fails before anything renders
        scheduler = RayScheduler(opts.ray_address) if opts.ray else LocalScheduler(opts.workers)
    seqs, notes = suite_sequences(opts.suite, opts.data, opts.sequences)
    methods, peers, peer_notes = available_methods(opts.methods, opts.peer_openvins)
    notes = notes + peer_notes
    for note in notes:
        log(f"note: {note}")
    out = Path(opts.out)
    trials = plan_trials(methods, seqs, opts.trials, opts.max_frames, opts.threads,
                         opts.device, str(out / "trajectories"), peers)
    info = {"schema": SCHEMA, "suite": opts.suite, "methods": methods,
            "sequences": [{"name": s.name, "path": portable_path(s.path), "source": s.source}
                          for s in seqs],
            "trials": opts.trials, "seeds": sorted({t.seed for t in trials}),
            "max_frames": opts.max_frames, "threads": opts.threads, "device": opts.device,
            "scheduler": "ray" if opts.ray else f"local ({opts.workers} at a time)",
            "notes": notes, "machine": machine_info(),
            "peers": {n: peer_identity(b) for n, b in peers.items()}}
    log(f"suite {opts.suite}: {len(methods)} methods x {len(seqs)} sequences x "
        f"{opts.trials} trials = {len(trials)} runs")
    return run_suite(trials, out, scheduler, info)


def available_methods(methods: Iterable[str], openvins: str | None = None
                      ) -> tuple[list[str], dict[str, str], list[str]]:
    """The methods that can run (a peer only when its binary is found: ``openvins``, else
    ``$AVIO_PEER_OPENVINS``), each peer's binary, and a note per peer left out."""
    methods = list(methods)
    if "openvins" not in methods:
        return methods, {}, []
    binary, note = find_openvins(openvins)
    if binary is None:
        return [m for m in methods if m != "openvins"], {}, [note]
    return methods, {"openvins": str(binary)}, []


def run_suite(trials: list[Trial], out: Path, scheduler: Scheduler, info: dict) -> dict:
    """Run the trials not finished in ``out/benchmark.json`` yet, saving after each one; then
    write the report. Returns the final JSON document."""
    json_path = out / "benchmark.json"
    previous = load_previous(json_path)
    done = {_key_of(r): r for r in previous if r.get("status") == "ok"}
    planned = [_key_of(t.key()) for t in trials]
    kept = [r for r in previous if _key_of(r) in done or _key_of(r) not in set(planned)]
    todo = [t for t in trials if _key_of(t.key()) not in done]
    skipped = len(trials) - len(todo)
    if skipped:
        log(f"resume: {skipped} of {len(trials)} runs already finished in {json_path}, skipped")
    rows = {_key_of(r): r for r in kept}
    doc = {**info, "planned": len(trials), "skipped_finished": skipped}
    common = CommonFrames({t.sequence: t.path for t in trials}, out / "trajectories")
    start = time.perf_counter()
    for n, (i, (row, error)) in enumerate(scheduler.run(run_trial, todo), 1):
        t = todo[i]
        if error is not None:
            row = {**t.key(), "status": "failed", "error": error}
        rows[_key_of(row)] = row
        log(f"[{n}/{len(todo)}] {t.label()}: {_brief(row)} ({time.perf_counter() - start:.0f} s)")
        common.update(_planned_runs(rows, planned), {(t.sequence, t.seed)})
        doc["common_frames"] = common.summaries()
        write_report(out, _save(json_path, doc, list(rows.values()), planned))  # a table so far
    common.update(_planned_runs(rows, planned))  # every group (resumed runs included)
    doc["common_frames"] = common.summaries()
    doc = _save(json_path, doc, list(rows.values()), planned, finished=True)
    write_report(out, doc)
    return doc


def _planned_runs(rows: dict[tuple, dict], planned: list[tuple]) -> list[dict]:
    keys = set(planned)
    return [r for k, r in rows.items() if k in keys]


def _brief(row: dict) -> str:
    if row["status"] != "ok":
        return f"FAILED: {row['error']}"
    ate = row.get("ate_se3_m") if METHODS[row["method"]].mode == "vio" else row.get("ate_sim3_m")
    return f"ATE {_num(ate)} m, {row['fps']:.1f} frames/s, {_num(row['peak_rss_mb'], 0)} MB"


def _save(path: Path, doc: dict, runs: list[dict], planned: list[tuple],
          finished: bool = False) -> dict:
    """benchmark.json with every run (planned ones first, in plan order) and the aggregates
    of the planned ones (atomic)."""
    order = {k: i for i, k in enumerate(planned)}
    runs = sorted(runs, key=lambda r: order.get(_key_of(r), len(order)))
    doc = {**doc, "finished": finished, "runs": runs,
           "aggregates": aggregate([r for r in runs if _key_of(r) in order])}
    atomic_write_text(path, json.dumps(doc, indent=2, default=str) + "\n")
    return doc


# --------------------------------------------------------------------------- aggregation

METRICS = ("ate_se3_m", "ate_sim3_m", "rpe_1m_m", "fps", "peak_rss_mb", "reinitialisations",
           "wall_s", "ate_se3_from_init_m", "ate_common_se3_m", "ate_common_sim3_m",
           "common_frames", "posed_frames")
COMMON_TOL_S = 0.01  # poses of two methods this close in time are the same frame (as ATE's)


def spread(values: Iterable[float | None]) -> dict | None:
    """Median, min, max and quartiles of the values that are not None (None if none)."""
    v = sorted(float(x) for x in values if x is not None and math.isfinite(x))
    if not v:
        return None
    q1, q3 = np.percentile(v, [25, 75])
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "q1": float(q1),
            "q3": float(q3), "n": len(v)}


def aggregate(runs: list[dict]) -> list[dict]:
    """Per (method, sequence): trials, failures and the :func:`spread` of each metric and of
    each stage's milliseconds, over the finished runs."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["method"], r["sequence"]), []).append(r)
    out = []
    for (method, seq), rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        stages = sorted({k for r in ok for k in r.get("stage_ms", {})})
        out.append({"method": method, "sequence": seq, "trials": len(rs),
                    "failed": len(rs) - len(ok),
                    **{m: spread(r.get(m) for r in ok) for m in METRICS},
                    "stage_ms": {s: spread(r["stage_ms"].get(s) for r in ok) for s in stages}})
    return out


# --------------------------------------------------------------------------- common frames


def common_times(times: list[np.ndarray], tol_s: float = COMMON_TOL_S) -> np.ndarray:
    """The times (of the shortest trajectory) that every trajectory poses within ``tol_s``,
    each matched to a different pose of every trajectory."""
    tol = int(round(tol_s * 1e9))
    ref = min(times, key=len)
    keep = np.ones(len(ref), dtype=bool)
    for t in times:
        keep &= np.abs(t[nearest_rows(t, ref)] - ref) <= tol
    common = ref[keep]
    for t in times:  # two times matched to one pose (tol over half the frame spacing): drop
        idx = nearest_rows(t, common)
        common = common[np.r_[True, np.diff(idx) > 0]] if len(common) else common
    return common


class CommonFrames:
    """The ATE of every run on the frames that all methods of its (sequence, seed) pose,
    recomputed from the saved trajectories as the group's runs arrive."""

    FIELDS = ("common_frames", "ate_common_se3_m", "ate_common_sim3_m")

    def __init__(self, paths: dict[str, str], trajectory_dir: Path,
                 tol_s: float = COMMON_TOL_S) -> None:
        self.paths, self.dir, self.tol_s = paths, trajectory_dir, tol_s
        self._gt: dict[str, Trajectory | None] = {}
        self.groups: dict[tuple[str, int], dict] = {}

    def groundtruth(self, sequence: str) -> Trajectory | None:
        """The sequence's ground truth (read once; None when it has none)."""
        if sequence not in self._gt:
            try:
                with open_sequence(self.paths[sequence]) as seq:
                    gt = seq.groundtruth
            except (AvioError, KeyError) as exc:
                log(f"common frames of {sequence}: no ground truth ({exc})")
                gt = None
            self._gt[sequence] = None if gt is None else Trajectory.from_groundtruth(gt)
        return self._gt[sequence]

    def update(self, runs: list[dict], only: set[tuple[str, int]] | None = None) -> None:
        """Recompute the groups of ``runs`` (those in ``only``, if given), writing the fields
        into the runs."""
        groups: dict[tuple[str, int], list[dict]] = {}
        for r in runs:
            if r.get("status") == "ok" and (only is None or (r["sequence"], r["seed"]) in only):
                groups.setdefault((r["sequence"], r["seed"]), []).append(r)
        for key, rs in groups.items():
            for r in rs:
                r.update(dict.fromkeys(self.FIELDS))
            summary = self._group(rs)
            if summary is None:
                self.groups.pop(key, None)
            else:
                self.groups[key] = {"sequence": key[0], "seed": key[1], **summary}

    def _group(self, runs: list[dict]) -> dict | None:
        trajs = []
        for r in runs:
            f = self.dir / trajectory_name(r["method"], r["sequence"], r["seed"])
            if f.is_file():
                trajs.append((r, read_tum(f)))
        if len(trajs) < 2 or (gt := self.groundtruth(runs[0]["sequence"])) is None:
            return None
        common = common_times([tr.t_ns for _, tr in trajs], self.tol_s)
        for r, tr in trajs:
            r["common_frames"] = len(common)
            if len(common) < 3:  # no alignment
                continue
            i = nearest_rows(tr.t_ns, common)
            for align in ("se3", "sim3"):
                try:
                    r[f"ate_common_{align}_m"] = ate(tr.t_ns[i], tr.p_wb[i], tr.R_wb[i], gt,
                                                     align=align, max_diff_s=self.tol_s)["rmse"]
                except EvaluationError:  # too few common frames, or a still estimate
                    pass
        return {"methods": [r["method"] for r, _ in trajs], "frames": len(common),
                "tolerance_s": self.tol_s}

    def summaries(self) -> list[dict]:
        """One entry per group: its methods and how many frames they all pose."""
        return [self.groups[k] for k in sorted(self.groups)]


# --------------------------------------------------------------------------- the report


def _num(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _cell(agg: dict | None, metric: str, digits: int) -> str:
    """``median (min–max)`` of one aggregate, ``failed`` or ``–``."""
    if agg is None:
        return "–"
    s = agg.get(metric)
    if s is None:
        return "failed" if agg["failed"] else "–"
    text = _num(s["median"], digits)
    if s["n"] > 1:
        text += f" ({_num(s['min'], digits)}–{_num(s['max'], digits)})"
    return text + (f" [{agg['failed']} failed]" if agg["failed"] else "")


def _table(doc: dict, metric_of: Callable[[Method], str], digits: int,
           methods: list[str] | None = None) -> list[str]:
    """One row per method (of ``methods``, default all), one column per sequence, and the
    average of the row's medians."""
    seqs = [s["name"] for s in doc["sequences"]]
    aggs = {(a["method"], a["sequence"]): a for a in doc["aggregates"]}
    lines = ["| method | mode | " + " | ".join(seqs) + " | average |",
             "|---|---|" + "---|" * (len(seqs) + 1)]
    for name in doc["methods"] if methods is None else methods:
        m = METHODS[name]
        metric = metric_of(m)
        cells, medians = [], []
        for s in seqs:
            a = aggs.get((name, s))
            cells.append(_cell(a, metric, digits))
            if a is not None and a.get(metric) is not None:
                medians.append(a[metric]["median"])
        avg = _num(statistics.mean(medians), digits) if medians else "–"
        if medians and len(medians) < len(seqs):
            avg += f" ({len(medians)} of {len(seqs)})"
        mark = "VIO, SE(3)" if m.align == "se3" else "VO, Sim(3)†"
        lines.append(f"| {name} | {mark} | " + " | ".join(cells) + f" | {avg} |")
    return lines


def markdown(doc: dict) -> str:
    """benchmark.md: the ATE table (Table-1 layout), the frames/s table, failures, notes."""
    mach = doc["machine"]
    load = ", ".join(f"{x:.2f}" for x in mach["load_avg"])
    lines = [f"# Benchmark suite `{doc['suite']}`", "",
             f"{doc['trials']} trial(s) per cell (seeds {doc['seeds']}), median (min–max); "
             f"max frames: {doc['max_frames'] or 'all'}; {doc['threads']} torch thread(s), "
             f"device {doc['device']}. Machine: {mach['cpus']} CPUs, load average {load} at "
             "the start (timings depend on what else runs).", "",
             "## ATE RMSE [m]", "",
             "VIO rows: SE(3) alignment (metric, no scale fitted). † VO rows: Sim(3) alignment "
             "(scale fitted; visual only is scale-free).", ""]
    lines += _table(doc, lambda m: "ate_se3_m" if m.align == "se3" else "ate_sim3_m", 3)
    lines += _common_section(doc)
    vio = [n for n in doc["methods"] if METHODS[n].mode == "vio"]
    if any(a.get("ate_se3_from_init_m") for a in doc["aggregates"] if a["method"] in vio):
        lines += ["", "## ATE RMSE [m] of the VIO rows from the initialisation on", "",
                  "SE(3), aligned on the poses from each run's (first) initialisation on; "
                  "a peer poses only from there, so its value is its ATE above.", ""]
        lines += _table(doc, lambda m: "ate_se3_from_init_m", 3, vio)
    lines += ["", "## Frames/s (whole run, initialisation included)", ""]
    lines += _table(doc, lambda m: "fps", 1)
    lines += ["", "## Methods", ""]
    lines += [f"- `{n}`: {METHODS[n].description}" for n in doc["methods"]]
    failed = [r for r in doc["runs"] if r.get("status") == "failed"]
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- {r['method']} x {r['sequence']} seed {r['seed']}: {r['error']}"
                  for r in failed]
    no_ate = [r for r in doc["runs"] if r.get("evaluation_error")]
    if no_ate:
        lines += ["", "## Runs without an ATE (shown as –)", ""]
        lines += [f"- {r['method']} x {r['sequence']} seed {r['seed']}: {r['evaluation_error']}"
                  for r in no_ate]
    if doc["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in doc["notes"]]
    return "\n".join(lines) + "\n"


def _common_section(doc: dict) -> list[str]:
    """The ATE table on the frames every method of a (sequence, seed) poses, with how many."""
    groups = doc.get("common_frames") or []
    if not groups:
        return []
    lines = ["", "## ATE RMSE [m] on the frames every method poses", "",
             f"Per sequence and seed, the frames whose pose every method of the table gives "
             f"(timestamps within {groups[0]['tolerance_s'] * 1e3:.0f} ms), each method aligned "
             "and scored on those alone: a method that poses fewer frames (a later "
             "initialisation) gains nothing. VIO rows SE(3), † VO rows Sim(3).", ""]
    lines += _table(doc, lambda m: "ate_common_se3_m" if m.align == "se3"
                    else "ate_common_sim3_m", 3)
    cells = []
    for s in doc["sequences"]:
        n = [g["frames"] for g in groups if g["sequence"] == s["name"]]
        cells.append("–" if not n else str(min(n)) if min(n) == max(n)
                     else f"{min(n)}–{max(n)}")
    lines.append("| *frames every method poses* | | " + " | ".join(cells) + " | |")
    lines += ["", "Frames each run poses:", ""] + _table(doc, lambda m: "posed_frames", 0)
    return lines


def plot_ate_vs_fps(path_png: Path, doc: dict) -> Path:
    """ATE (the method's own alignment) against frames/s, a point per (method, sequence)
    median with the min–max ATE as an error bar, a colour per method (atomic PNG)."""
    fig = Figure(figsize=(8, 5.2))
    FigureCanvasAgg(fig)  # Agg canvas: no display, no pyplot global state (as avio.eval.plot)
    ax = fig.subplots()
    colours = {n: f"C{i}" for i, n in enumerate(doc["methods"])}
    for name in doc["methods"]:
        m = METHODS[name]
        metric = "ate_se3_m" if m.align == "se3" else "ate_sim3_m"
        pts = [(a["fps"]["median"], a[metric]) for a in doc["aggregates"]
               if a["method"] == name and a["fps"] and a[metric]]
        if not pts:
            continue
        x = np.array([p[0] for p in pts])
        y = np.array([p[1]["median"] for p in pts])
        err = np.array([[p[1]["median"] - p[1]["min"], p[1]["max"] - p[1]["median"]]
                        for p in pts]).T
        align = "SE(3)" if m.align == "se3" else "Sim(3)"
        ax.errorbar(x, y, yerr=err, fmt="o" if m.mode == "vio" else "s", color=colours[name],
                    ms=5, capsize=2, lw=1, label=f"{name} ({align})")
    ax.set(xlabel="frames/s", ylabel="ATE RMSE [m]", yscale="log",
           title=f"ATE against speed, suite {doc['suite']} (median over trials)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    atomic_write_with(path_png, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    return path_png


def write_report(out: Path, doc: dict) -> None:
    """benchmark.md and ate_vs_fps.png from the JSON document (atomic writes)."""
    atomic_write_text(out / "benchmark.md", markdown(doc))
    plot_ate_vs_fps(out / "ate_vs_fps.png", doc)
