"""Ceilings of Table 3: what perfect or much better predictors would give, without training.

Each row replaces one predictor's output by a better one and tracks with frozen weights:
the bias GRU's prediction by the sequence's ground-truth bias (``I_GT``), the correspondence
predictor's targets by Lucas-Kanade-refined ones (``V_LK``, the best a photometric teacher could
hand over) or by the exact ones from depth (``V_GT``, synthetic only). If a ceiling does not
meet a floor, no amount of adaptation of that predictor will.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from avio.data.pose_interp import nearest_rows
from avio.data.sequence import Sequence, open_sequence
from avio.data.types import GroundTruth, ImuSamples
from avio.errors import ConfigError, GroundTruthError
from avio.eval.adaptation import (
    AdaptConfig,
    load_predictors,
    method_table,
    summarize_ablation,
    track_once,
)
from avio.frontend.ceiling import LucasKanadeTargets, TrueTargets
from avio.frontend.edges import EdgeSet, Frontend, TargetWrapper
from avio.io_utils import atomic_write_text
from avio.learning.teacher import SmoothingTeacher, WindowRecorder
from avio.vio.adaptive import Predictors

log = logging.getLogger(__name__)

# (name, targets: net | lk | lkn (LK on contrast-normalised images) | sm (the smoothing
#  teacher's: a frozen pass smoothed whole, avio.learning.teacher) | true,
#  bias: rw (random walk) | gt (ground truth), mode)
CEILINGS = (("V_PT+I_RW", "net", "rw", "vio"), ("V_PT+I_GT", "net", "gt", "vio"),
            ("V_LK+I_RW", "lk", "rw", "vio"), ("V_LK+I_GT", "lk", "gt", "vio"),
            ("V_LKN+I_RW", "lkn", "rw", "vio"), ("V_LKN+I_GT", "lkn", "gt", "vio"),
            ("V_SM+I_RW", "sm", "rw", "vio"),
            ("V_GT+I_RW", "true", "rw", "vio"), ("V_GT+I_GT", "true", "gt", "vio"),
            ("V_PT (VO)", "net", "rw", "vo"), ("V_LK (VO)", "lk", "rw", "vo"),
            ("V_LKN (VO)", "lkn", "rw", "vo"),
            ("V_GT (VO)", "true", "rw", "vo"))


class GroundTruthBias:
    """The ground-truth (accel, gyro) bias at the end of each IMU interval, in place of the
    bias GRU's prediction: the ceiling of a bias predictor."""

    def __init__(self, gt: GroundTruth, path: str | Path) -> None:
        if not gt.has_biases:
            raise GroundTruthError(path, "the ground truth has no bias columns")
        self.gt = gt

    def __call__(self, samples: ImuSamples, ba: np.ndarray, bg: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        k = int(nearest_rows(self.gt.t_ns, samples.t_ns[-1:])[0])
        return self.gt.ba[k].copy(), self.gt.bg[k].copy()


def available(seq: Sequence) -> list[tuple[str, str, str, str]]:
    """The rows ``seq`` can run: true targets need depth, the ground-truth bias its columns."""
    gt = seq.groundtruth
    return [row for row in CEILINGS
            if (row[1] != "true" or seq.has_depth)
            and (row[2] != "gt" or (gt is not None and gt.has_biases))]


class TeacherTargets(TargetWrapper):
    """``inner``'s patches and confidences with the smoothing teacher's targets where it
    gives them (both frames smoothed), the network's elsewhere."""

    def __init__(self, inner: Frontend, teacher: SmoothingTeacher) -> None:
        super().__init__(inner, "smoothed")
        self.teacher = teacher
        self.given: list[float] = []  # fraction of the edges the teacher gave, per call

    def _targets(self, es: EdgeSet) -> torch.Tensor:
        p = es.patches
        uv, ok = self.teacher.targets(p.frame.numpy(), p.uv.double().numpy(),
                                      p.inv_depth.double().numpy(), es.edge_patch.numpy(),
                                      es.edge_dst.numpy(), es.target_uv.detach().double().numpy())
        self.given.append(float(ok.double().mean()))
        return torch.where(ok[:, None], uv, es.target_uv.double())


def teacher_of(seq: Sequence, pred: Predictors, cfg: AdaptConfig, seed: int
               ) -> SmoothingTeacher:
    """The smoothing teacher of a frozen pass of ``pred`` over ``seq`` (patch choice
    ``seed``)."""
    recorder = WindowRecorder()
    track_once(seq, pred, cfg, False, None, seed=seed, on_frame=recorder.on_frame)
    return SmoothingTeacher.from_recorder(recorder)[0]


def _wrapper(targets: str, seq: Sequence, teacher: SmoothingTeacher | None = None
             ):  # noqa: ANN202
    if targets == "sm":
        return lambda fe: TeacherTargets(fe, teacher)
    if targets == "lk":
        return LucasKanadeTargets
    if targets == "lkn":
        return lambda fe: LucasKanadeTargets(fe, normalise=True)
    if targets == "true":
        return lambda fe: TrueTargets(fe, seq)
    return None


def ceilings(seqs: list[str | Path], out: str | Path, cfg: AdaptConfig, trials: int,
             weights: str | Path | None = None, progress: bool = False,
             calib: str | Path | None = None, methods: tuple[str, ...] | None = None,
             topics: Mapping[str, str | None] | None = None) -> dict:
    """Every available ceiling row (of ``methods``, default all) on ``seqs``, ``trials`` seeds
    each, with the pre-trained predictors; medians and improvement over V_PT+I_RW (SE(3)) or
    V_PT (VO) (Sim(3)) in ``ceilings.json`` / ``ceilings.md``. Runs are kept as they finish; a
    rerun skips them."""
    names = [row[0] for row in CEILINGS]
    unknown = set(methods or ()) - set(names)
    if unknown:
        raise ConfigError(f"unknown ceiling rows {sorted(unknown)}; known: {names}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pred = load_predictors(weights, None)
    path = out / "ceilings.json"
    runs: list[dict] = json.loads(path.read_text()).get("runs", []) if path.is_file() else []
    have = {(r["sequence"], r["method"], r["trial"]) for r in runs}
    for s in seqs:
        with open_sequence(s, calib=calib, **(topics or {})) as seq:
            if seq.groundtruth is None:
                raise GroundTruthError(s, "ceilings need ground truth")
            name = Path(s).name
            for method, targets, bias, mode in available(seq):
                if methods is not None and method not in methods:
                    continue
                for trial in range(trials):
                    if (name, method, trial) in have:
                        continue
                    run_cfg = dataclasses.replace(cfg, mode=mode, modules=("visual",))
                    source = GroundTruthBias(seq.groundtruth, s) if bias == "gt" else None
                    teacher = (teacher_of(seq, pred, run_cfg, trial) if targets == "sm"
                               else None)
                    result, m = track_once(seq, pred, run_cfg, source is not None, None,
                                           seed=trial, progress=progress,
                                           wrap_frontend=_wrapper(targets, seq, teacher),
                                           bias_source=source)
                    runs.append({"sequence": name, "method": method, "trial": trial,
                                 "mode": mode, "ate_se3_m": m["ate_se3"]["rmse"],
                                 "ate_sim3_m": m["ate_sim3"]["rmse"],
                                 "scale": m["ate_sim3"]["scale"],
                                 "epipolar_median_px": (m.get("epipolar") or {}).get("median_px"),
                                 "fps": result["frames"] / result["wall_s"]})
                    log.info("ceiling %s %s trial %d: SE(3) %.4f m, Sim(3) %.4f m, scale %.4f",
                             name, method, trial, runs[-1]["ate_se3_m"],
                             runs[-1]["ate_sim3_m"], runs[-1]["scale"])
                    _write(out, runs)
    return _write(out, runs)


def _write(out: Path, runs: list[dict]) -> dict:
    """``ceilings.json`` (runs + summary) and ``ceilings.md``, atomically."""
    summary = summarize_ablation(runs)
    for seq, methods in summary.items():
        for method, e in methods.items():
            e["scale_median"] = float(np.median([r["scale"] for r in runs
                                                 if r["sequence"] == seq
                                                 and r["method"] == method]))
    doc = {"runs": runs, "summary": summary}
    atomic_write_text(out / "ceilings.json", json.dumps(doc, indent=2) + "\n")
    lines = method_table(summary, [m for m, *_ in CEILINGS], lambda e: (
        f", Sim(3) {e['ate_sim3_median']:.4f}" if e["mode"] == "vio" else "")
        + f", scale {e['scale_median']:.3f}")
    note = ("Median over trials of the ATE RMSE in metres, pre-trained predictors: SE(3)-aligned "
            "for the VIO rows (their Sim(3) after it), Sim(3) for the visual-only (VO) rows; in "
            "brackets the improvement over V_PT+I_RW or V_PT (VO); scale: the Sim(3) alignment's "
            "scale (1 = metric). I_GT: the ground-truth bias as the learned bias. V_LK: the "
            "network's targets refined by Lucas-Kanade (window 21 px, full resolution). V_SM: "
            "the smoothing teacher's (a frozen pass solved whole, reprojected). V_GT: "
            "the exact targets from depth. Each keeps the network's patches and confidences.")
    atomic_write_text(out / "ceilings.md", "\n".join(lines) + "\n\n" + note + "\n")
    return doc
