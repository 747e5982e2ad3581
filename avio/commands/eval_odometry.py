"""Visual-odometry benchmark table: ATE (Sim(3)) and speed per sequence and front end.

python scripts/eval_odometry.py --data ../shared/data/euroc/MH_01_easy_frames_100-699 \
    data/synth_eval/* --frontend learned klt --json outputs/eval_odometry.json

Each (sequence, front end, seed) run also leaves its TUM trajectory in --out. Every run with
ground truth also checks the front end's matches against the true poses (epipolar distance of
each match's target, pixels; see avio/eval/epipolar.py): the one accuracy measure of the
matches themselves that real sequences without depth allow. ``oracle`` (exact
matches from ground-truth depth, synthetic sequences only) gives the tracking loop's ceiling.
``--seeds 0 1 2 3 4`` repeats every run with other random patch choices and adds the median,
min and max ATE per (sequence, front end), as DPVO reports the median of five runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from pathlib import Path
from typing import Literal

from avio.cli import (
    add_config_args,
    add_device_arg,
    add_learned_frontend_args,
    parse_config,
    print_config,
)
from avio.errors import ConfigError
from avio.vio.visual_odometry import VoConfig

FRONTENDS = ("learned", "klt", "oracle")


@dataclasses.dataclass(frozen=True)
class OdometryEvalConfig:
    """One odometry evaluation: sequences x front ends x seeds, and how each run tracks."""

    data: tuple[str, ...]
    frontend: tuple[Literal["learned", "klt", "oracle"], ...] = ("learned", "klt")
    seeds: tuple[int, ...] = (VoConfig.seed,)
    mode: Literal["vo", "vio"] = "vo"  # vo: visual only (Sim(3)); vio: visual-inertial
    backend: Literal["gtsam", "torch"] = "gtsam"  # vio only
    imu_bias: Literal["learned", "random-walk"] = "learned"  # vio only
    weights: str | None = None  # learned: None = the shipped weights
    iterations: int = 1  # learned: network calls per round
    input_size: tuple[int, int] | None = None  # learned: largest image it sees (W, H)
    # learned: what runs the encoder (None: onnx on the CPU, torch on cuda)
    encoder_runtime: Literal["onnx", "torch"] | None = None
    edge_reuse_px: float | None = None  # learned: None = the default (0: read every edge afresh)
    precision: Literal["auto", "fp32", "bf16"] = "auto"  # learned: per-edge networks' float type
    skip_flow_frac: float | None = None  # vio: None = VioConfig's default (frames left out)
    start: int = 0  # first frame of every sequence
    max_frames: int | None = None
    out: str = "outputs/eval_odometry"  # folder for the trajectories
    json: str | None = None  # also write the table here
    threads: int = 2
    device: Literal["cpu", "cuda"] = "cpu"  # the learned front end and the torch window
    tracking: VoConfig = VoConfig()  # vio runs cap the keyframe gap at 3 on top

    def __post_init__(self) -> None:
        if not self.data or not self.frontend or not self.seeds:
            raise ConfigError("data, frontend and seeds must each list at least one entry")
        if min(self.iterations, self.threads) < 1 or self.start < 0:
            raise ConfigError(f"iterations and threads must be >= 1 and start >= 0, got "
                              f"{self.iterations}, {self.threads}, {self.start}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"max_frames must be >= 1 (or null), got {self.max_frames}")


# option dest -> config key (dotted: inside ``tracking``)
_KEYS = {
    "data": "data", "frontend": "frontend", "seeds": "seeds", "mode": "mode",
    "backend": "backend", "imu_bias": "imu_bias", "weights": "weights",
    "iterations": "iterations", "input_size": "input_size", "start": "start",
    "encoder_runtime": "encoder_runtime", "edge_reuse_px": "edge_reuse_px",
    "precision": "precision",
    "skip_flow_frac": "skip_flow_frac",
    "max_frames": "max_frames", "out": "out", "json": "json", "threads": "threads",
    "device": "device",
    "patches": "tracking.patches_per_frame", "updates": "tracking.updates",
    "confidence_power": "tracking.confidence_power",
    "edge_frame_radius": "tracking.edge_frame_radius",
}


def build_parser() -> argparse.ArgumentParser:
    """Every option; the defaults are :class:`OdometryEvalConfig`'s."""
    d = OdometryEvalConfig(data=("-",))
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_args(p)
    p.add_argument("--data", nargs="+", help="ASL sequence folders (required without --config)")
    p.add_argument("--frontend", nargs="+", default=list(d.frontend), choices=FRONTENDS)
    add_learned_frontend_args(p, "learned: network calls per round")
    p.add_argument("--start", type=int, default=d.start, help="first frame of every sequence")
    p.add_argument("--max-frames", type=int, default=d.max_frames)
    p.add_argument("--patches", type=int, default=d.tracking.patches_per_frame,
                   help="patches per frame (default %(default)s)")
    p.add_argument("--updates", type=int, default=d.tracking.updates,
                   help="front end + solver rounds per frame (default %(default)s)")
    p.add_argument("--confidence-power", type=float, default=None,
                   help="solver weight = front-end confidence ** this (default: the front "
                        "end's own, learned 3, KLT 1)")
    p.add_argument("--edge-frame-radius", type=int, default=None,
                   help="edge budget: link patches to window frames at most this many "
                        "positions away (default: every window frame)")
    p.add_argument("--skip-flow-frac", type=float, default=d.skip_flow_frac, metavar="FRAC",
                   help="vio: leave out frames that moved less than this fraction of the "
                        "width (default: VioConfig's; 0: track every frame)")
    p.add_argument("--out", default=d.out, help="folder for trajectories")
    p.add_argument("--json", default=None, help="write the table here too")
    p.add_argument("--threads", type=int, default=d.threads)
    add_device_arg(p, "the learned front end and the torch window solver")
    p.add_argument("--mode", choices=("vo", "vio"), default=d.mode,
                   help="vo: visual only (Sim(3)); vio: visual-inertial (also SE(3))")
    p.add_argument("--backend", choices=("gtsam", "torch"), default=d.backend, help="vio only")
    p.add_argument("--imu-bias", choices=("learned", "random-walk"), default=d.imu_bias,
                   help="vio only")
    p.add_argument("--seeds", type=int, nargs="+", default=list(d.seeds),
                   help="random seeds of the patch choice; one run each (default %(default)s)")
    return p


def config_from_args(p: argparse.ArgumentParser, a: argparse.Namespace, given: set[str]
                     ) -> OdometryEvalConfig:
    """The evaluation's config: ``--config``'s file, then the options given here (without a
    file, every option, so that the parser's defaults apply)."""
    from avio.config_io import load_config

    if a.config is None and "data" not in given:
        p.error("--data is required without --config")
    keys = given if a.config is not None else set(_KEYS)
    over = {key: getattr(a, dest) for dest, key in _KEYS.items() if dest in keys}
    return load_config(a.config, OdometryEvalConfig, over)


def main(argv: list[str] | None = None) -> int:
    cfg, a = parse_config(build_parser(), argv, config_from_args)
    if a.print_config:
        return print_config(cfg)

    from avio.config_io import config_to_dict
    from avio.data import open_sequence
    from avio.devices import resolve_device
    from avio.eval.odometry import evaluate_run, save_trajectory
    from avio.io_utils import atomic_write_text
    from avio.threads import set_threads
    from avio.vio.run import make_frontend, run_visual_inertial, run_visual_odometry
    from avio.vio.visual_inertial import VioConfig

    resolve_device(cfg.device)
    set_threads(cfg.threads)
    rows = []
    labels = sequence_labels(list(cfg.data))
    runs = [(data, name, seed) for data in cfg.data for name in cfg.frontend
            for seed in cfg.seeds]
    base = cfg.tracking
    for data, name, seed in runs:
        config = dataclasses.replace(base, seed=seed)
        with open_sequence(data, start=cfg.start) as seq:
            if name == "oracle" and not seq.has_depth:
                continue
            learned = name == "learned"
            fe = make_frontend(name, cfg.weights if learned else None,
                               cfg.iterations if learned else 1, seq=seq,
                               input_size=cfg.input_size if learned else None,
                               encoder_runtime=cfg.encoder_runtime,
                               edge_reuse_px=cfg.edge_reuse_px if learned else None,
                               precision=cfg.precision, device=cfg.device)
            if cfg.mode == "vio":
                skip = {} if cfg.skip_flow_frac is None else {"skip_flow_frac": cfg.skip_flow_frac}
                vcfg = VioConfig(tracking=dataclasses.replace(config, max_keyframe_gap=3),
                                 backend=cfg.backend, imu_bias=cfg.imu_bias, **skip)
                res = run_visual_inertial(seq, fe, vcfg, cfg.max_frames, record_edges=True,
                                          device=cfg.device)
            else:
                res = run_visual_odometry(seq, fe, config, cfg.max_frames, record_edges=True)
            ev = evaluate_run(res, seq) or {}
        stem = labels[data].replace("/", "_") + f"_{name}"
        stem += f"_seed{seed}" if len(cfg.seeds) > 1 else ""
        traj = save_trajectory(res, Path(cfg.out) / f"{stem}.txt")
        row = {"sequence": labels[data], "frontend": name, "seed": seed, "mode": cfg.mode,
               "frames": res["frames"], "skipped_frames": res.get("skipped_frames", 0),
               "fps": res["frames"] / res["wall_s"], "trajectory": str(traj),
               "network_input_size": getattr(fe, "input_size", None)}
        if ev:
            row.update(ate_sim3_m=ev["ate_sim3"]["rmse"], scale=ev["ate_sim3"]["scale"],
                       ate_se3_m=ev["ate_se3"]["rmse"], path_m=ev["groundtruth_path_m"])
            if "rpe_1m_sim3" in ev:
                row["rpe_1m_sim3_m"] = ev["rpe_1m_sim3"]["rmse"]
            row["epipolar"] = ev["epipolar"]
            if "anchoring" in ev:
                row["anchoring"] = ev["anchoring"]
        if cfg.mode == "vio":
            row.update(init=res["init"], reinitialisations=len(res["reinitialisations"]))
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    summary = summarize_seeds(rows)
    out = {"config": config_to_dict(cfg), "seeds": list(cfg.seeds), "rows": rows,
           "summary": summary}
    text = json.dumps(out, indent=2)
    print(text)
    print("\n| sequence | front end | seed | ATE Sim(3) m | ATE SE(3) m | RPE 1 m | "
          "epipolar median px | within 1 px | start error kept | frames/s |", file=sys.stderr)
    print("|---|---|---|---|---|---|---|---|---|---|", file=sys.stderr)
    nan = float("nan")
    for r in rows:
        epi = r.get("epipolar", {})
        print(f"| {r['sequence']} | {r['frontend']} | {r['seed']} | "
              f"{r.get('ate_sim3_m', nan):.4f} | {r.get('ate_se3_m', nan):.4f} | "
              f"{r.get('rpe_1m_sim3_m', nan):.4f} | "
              f"{epi.get('median_px', nan):.3f} | {epi.get('within_1px', nan):.3f} | "
              f"{r.get('anchoring', {}).get('kept_share', nan):.2f} | "
              f"{r['fps']:.2f} |", file=sys.stderr)
    if len(cfg.seeds) > 1:
        print(f"\n| sequence | front end | median ATE Sim(3) of {len(cfg.seeds)} m | min | max | "
              "median ATE SE(3) m | min | max | median epipolar px |", file=sys.stderr)
        print("|---|---|---|---|---|---|---|---|---|", file=sys.stderr)
        for r in summary:
            epi = r["epipolar_median_px"]
            print(f"| {r['sequence']} | {r['frontend']} | {r['ate_sim3_median_m']:.4f} | "
                  f"{r['ate_sim3_min_m']:.4f} | {r['ate_sim3_max_m']:.4f} | "
                  f"{r['ate_se3_median_m']:.4f} | {r['ate_se3_min_m']:.4f} | "
                  f"{r['ate_se3_max_m']:.4f} | {nan if epi is None else epi:.3f} |",
                  file=sys.stderr)
    if cfg.json:
        atomic_write_text(cfg.json, text + "\n")
    return 0


def sequence_labels(folders: list[str]) -> dict[str, str]:
    """Each folder's name, or ``parent/name`` where two folders share a name (one size of a
    sequence rendered twice), so that rows and trajectory files never mix them up."""
    names = [Path(f).resolve().name for f in folders]
    return {f: n if names.count(n) == 1 else f"{Path(f).resolve().parent.name}/{n}"
            for f, n in zip(folders, names, strict=True)}


def summarize_seeds(rows: list[dict]) -> list[dict]:
    """Median, min and max ATE over the seeds of each (sequence, front end) with ground truth,
    and the median over the runs of their median epipolar error."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if "ate_sim3_m" in r:
            groups.setdefault((r["sequence"], r["frontend"]), []).append(r)
    out = []
    for (seq, fe), runs in groups.items():
        v = [r["ate_sim3_m"] for r in runs]
        epi = [r["epipolar"]["median_px"] for r in runs if "median_px" in r.get("epipolar", {})]
        out.append({"sequence": seq, "frontend": fe, "runs": len(v),
                    "ate_sim3_median_m": statistics.median(v), "ate_sim3_min_m": min(v),
                    "ate_sim3_max_m": max(v),
                    "ate_se3_median_m": statistics.median(r["ate_se3_m"] for r in runs),
                    "ate_se3_min_m": min(r["ate_se3_m"] for r in runs),
                    "ate_se3_max_m": max(r["ate_se3_m"] for r in runs),
                    "epipolar_median_px": statistics.median(epi) if epi else None})
    return out


def cli() -> None:
    """Console entry point ``avio-eval``."""
    from avio.cli import run_main

    sys.exit(run_main(main))
