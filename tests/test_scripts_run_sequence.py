"""The main job and the odometry table, run as a user runs them (subprocess, real files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from avio.data.synthetic import generate_sequence
from avio.eval.trajectory import read_tum

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "short"
    # seed 21 stands still for ~2 s (as EuRoC's starts), then moves: track frames 40-64
    generate_sequence(out, "euroc_like", 3.3, seed=21, progress=False, width=376, height=240)
    return out


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("frontend", ["learned", "klt"])
def test_run_sequence_writes_trajectory_summary_and_plot(short_seq: Path, tmp_path: Path,
                                                         frontend: str) -> None:
    out = tmp_path / "out"
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--frontend", frontend,
              "--start", "40", "--max-frames", "25", "--out", str(out), "--no-progress",
              "--threads", "1"])
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads(p.stdout)
    assert summary["frontend"] == frontend and summary["tracking"]["frames"] == 25
    traj = read_tum(out / "trajectory.txt")
    assert len(traj) == 25
    ate = summary["metrics"]["ate_sim3"]
    assert ate["n"] == 25 and 0 <= ate["rmse"] < 0.05
    assert (out / "trajectory.png").stat().st_size > 10_000
    assert "ATE (Sim(3))" in p.stderr


def test_eval_odometry_table(short_seq: Path, tmp_path: Path) -> None:
    js = tmp_path / "table.json"
    p = _run(["scripts/eval_odometry.py", "--data", str(short_seq), "--frontend", "oracle",
              "klt", "--start", "40", "--max-frames", "25", "--out", str(tmp_path / "tr"),
              "--json", str(js), "--threads", "1"])
    assert p.returncode == 0, p.stderr
    rows = json.loads(js.read_text())["rows"]
    assert [r["frontend"] for r in rows] == ["oracle", "klt"]
    assert rows[0]["ate_sim3_m"] < 0.01 and all(r["frames"] == 25 for r in rows)
    assert "| short | klt |" in p.stderr
    # matches checked against the true poses: the oracle's are exact, KLT's are not
    oracle, klt = (r["epipolar"] for r in rows)
    assert oracle["matches_used"] > 500 and klt["matches_used"] > 500
    assert oracle["median_px"] < 0.01 < klt["median_px"] < 2.0


def test_eval_odometry_repeats_runs_over_seeds(short_seq: Path, tmp_path: Path) -> None:
    """``--seeds`` gives one run per seed (other patch choices) and their median, min, max."""
    js = tmp_path / "table.json"
    p = _run(["scripts/eval_odometry.py", "--data", str(short_seq), "--frontend", "oracle",
              "--start", "40", "--max-frames", "20", "--out", str(tmp_path / "tr"),
              "--json", str(js), "--threads", "1", "--seeds", "3", "4", "5"])
    assert p.returncode == 0, p.stderr
    table = json.loads(js.read_text())
    rows, summary = table["rows"], table["summary"]
    assert [r["seed"] for r in rows] == [3, 4, 5] and table["seeds"] == [3, 4, 5]
    trajs = [read_tum(r["trajectory"]) for r in rows]
    assert len({r["trajectory"] for r in rows}) == 3
    assert not np.allclose(trajs[0].p_wb, trajs[1].p_wb)  # other patches, other estimate
    ates = sorted(r["ate_sim3_m"] for r in rows)
    (s,) = summary
    assert s["runs"] == 3 and s["ate_sim3_median_m"] == ates[1]
    assert (s["ate_sim3_min_m"], s["ate_sim3_max_m"]) == (ates[0], ates[2])
    epi = sorted(r["epipolar"]["median_px"] for r in rows)
    assert s["epipolar_median_px"] == epi[1]
    assert "median ATE of 3" in p.stderr


def test_eval_odometry_labels_keep_same_named_sequences_apart(tmp_path: Path) -> None:
    """One sequence rendered at two sizes (same folder name) gives two labels, two files."""
    labels = load_script("eval_odometry").sequence_labels(
        [str(tmp_path / "s376" / "room"), str(tmp_path / "s752" / "room"),
         str(tmp_path / "s752" / "hall")])
    assert list(labels.values()) == ["s376/room", "s752/room", "hall"]
