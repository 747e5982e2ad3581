"""Measuring the adaptive mode (``avio.vio.adaptive``): its replay with ground-truth metrics and
the paper's Fig. 4 / Fig. 5 plots (:func:`adapt`), and the Table 3 ablation of the adapted
predictors (:func:`ablation`). The learning itself, the safety gate and the checkpoints are the
adaptive mode's; this module only measures them."""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Mapping
from collections.abc import Sequence as Sequence_
from pathlib import Path
from typing import Any

import numpy as np

from avio.data.sequence import Sequence, open_sequence
from avio.errors import ConfigError
from avio.eval.epipolar import pair_epipolar
from avio.eval.odometry import evaluate_run
from avio.eval.trajectory import Trajectory, read_tum
from avio.frontend.edges import Frontend
from avio.frontend.learned import LearnedFrontend
from avio.frontend.refined import RefinedFrontend
from avio.io_utils import atomic_write_text
from avio.vio import adaptive
from avio.vio.adaptive import (  # noqa: F401  (re-exported: the adaptive mode's public names)
    BIAS_FILE,
    CHECKPOINT_FILE,
    FRONTEND_FILE,
    KILL_AT_ENV,
    LOG_COLUMNS,
    MODES,
    REFINER_FILE,
    AdaptConfig,
    GateState,
    Predictors,
    apply_gate,
    fmt_metric,
    kill_point,
    load_predictors,
    log_row,
    make_learner,
    write_log,
)

log = logging.getLogger(__name__)


def track_once(seq: Sequence, pred: Predictors, cfg: AdaptConfig, bias_in_ba: bool,
               learner: object | None, seed: int | None = None, progress: bool = False,
               **kwargs: Any) -> tuple[dict, dict | None]:
    """:func:`avio.vio.adaptive.track_once` measured against ``seq``'s ground truth
    (:func:`avio.eval.odometry.evaluate_run`; None without it)."""
    return adaptive.track_once(seq, pred, cfg, bias_in_ba, learner, seed, progress,
                               measure=evaluate_run, **kwargs)


def adapt(data: str | Path, evals: list[str | Path], cfg: AdaptConfig, out: str | Path,
          weights: str | Path | None = None, bias_weights: str | Path | None = None,
          resume: bool = False, progress: bool = True, calib: str | Path | None = None,
          topics: Mapping[str, str | None] | None = None, device: str = "cpu") -> list[dict]:
    """The adaptive mode's replay (:func:`avio.vio.adaptive.replay`, learning on ``device``)
    with every pass measured against ground truth, then its plots; returns the log rows."""
    rows = adaptive.replay(data, evals, cfg, out, weights, bias_weights, resume, progress,
                           calib, topics, measure=evaluate_run, device=device)
    plot_adaptation(Path(out), rows, Path(data), {"calib": calib, **(topics or {})})
    return rows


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


def ablation_rows(methods: Sequence_[str] | None = None) -> tuple[tuple, ...]:
    """The rows of :data:`ABLATION` named in ``methods`` (all of them for None), in the
    table's order; a ConfigError names the unknown ones and the known ones."""
    if methods is None:
        return ABLATION
    known = [m for m, *_ in ABLATION]
    unknown = [m for m in methods if m not in known]
    if unknown or not methods:
        raise ConfigError(f"ablation methods must be some of {', '.join(known)}; got "
                          f"{', '.join(unknown) if unknown else 'none'}")
    wanted = set(methods)
    return tuple(row for row in ABLATION if row[0] in wanted)


def ablation(seqs: list[str | Path], out: str | Path, cfg: AdaptConfig, trials: int,
             weights: str | Path | None = None, progress: bool = False,
             calib: str | Path | None = None,
             topics: Mapping[str, str | None] | None = None,
             methods: Sequence_[str] | None = None) -> dict:
    """Table 3 on ``seqs``: the pre-trained (PT) and adapted (AD, read from ``out``) visual
    predictor and bias model in every combination (or the rows named in ``methods``),
    ``trials`` seeds each; medians and the improvement over V_PT+I_RW (VIO, SE(3) ATE) and
    V_PT (visual only, Sim(3) ATE). Runs are kept in ``ablation.json`` as they finish, and a
    rerun skips those already there."""
    rows = ablation_rows(methods)
    out = Path(out)
    open_kw = {"calib": calib, **(topics or {})}
    pt = load_predictors(weights, None)
    ad = load_predictors(out / FRONTEND_FILE,
                         out / BIAS_FILE if (out / BIAS_FILE).is_file() else None,
                         out / REFINER_FILE if (out / REFINER_FILE).is_file() else None)
    path = out / "ablation.json"
    runs: list[dict] = []
    if path.is_file():
        runs = json.loads(path.read_text()).get("runs", [])
    have = {(r["sequence"], r["method"], r["trial"]) for r in runs}
    for s in seqs:
        name = Path(s).name
        for method, v_ad, bias, mode in rows:
            for trial in range(trials):
                if (name, method, trial) in have:
                    continue
                pred = Predictors((ad if v_ad else pt).net,
                                  (ad if bias == "ad" else pt).bias_net, pt.frontend_source, {},
                                  ad.refiner if v_ad else None)
                run_cfg = dataclasses.replace(cfg, mode=mode, modules=("visual",))
                with open_sequence(s, **open_kw) as seq:
                    result, metrics = track_once(seq, pred, run_cfg, bias != "rw", None,
                                                 seed=trial, progress=progress)
                row = log_row(0, name, mode, result, metrics, None, bias != "rw", None)
                runs.append({"sequence": name, "method": method, "trial": trial, "mode": mode,
                             **{k: row[k] for k in ("ate_se3_m", "ate_sim3_m",
                                                    "epipolar_median_px", "fps")}})
                log.info("ablation %s %s trial %d: SE(3) %s m, Sim(3) %s m", name, method,
                         trial, fmt_metric(row["ate_se3_m"]), fmt_metric(row["ate_sim3_m"]))
                _write_ablation(out, runs)
    pairs = {}
    for s in seqs:
        with open_sequence(s, **open_kw) as seq:
            if seq.groundtruth is not None:
                log.info("ablation %s: two-frame epipolar check of both visual predictors",
                         Path(s).name)
                pairs[Path(s).name] = {
                    v: pair_epipolar(seq, _pair_frontend(pr), max_frames=cfg.max_frames)
                    for v, pr in (("V_PT", pt), ("V_AD", ad))}
    return _write_ablation(out, runs, pairs)


def _pair_frontend(pred: Predictors) -> Frontend:
    """The front end of the two-frame check: the network, and its refiner when it has one."""
    fe = LearnedFrontend(net=pred.net, edge_reuse_px=0.0)
    return fe if pred.refiner is None else RefinedFrontend(fe, pred.refiner)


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
