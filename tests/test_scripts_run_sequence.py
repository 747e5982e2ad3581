"""The main job and the odometry table, run as a user runs them (subprocess, real files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script

from avio.data.synthetic import generate_sequence
from avio.eval.trajectory import read_tum

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # each test runs the main job or the odometry table as a script


@pytest.fixture(scope="module")
def short_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "short"
    # seed 21 stands still for ~2 s (as EuRoC's starts), then moves: track frames 40-64
    generate_sequence(out, "euroc_like", 3.3, seed=21, progress=False, width=376, height=240)
    return out


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=600)


@pytest.mark.parametrize("frontend", ["learned", "klt"])
def test_run_sequence_vio_writes_metric_trajectory_keyframes_summary(
        short_seq: Path, tmp_path: Path, frontend: str) -> None:
    out = tmp_path / "out"
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--frontend", frontend,
              "--out", str(out), "--no-progress", "--threads", "1", "--json", "-"])
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads(p.stdout)  # --json -: the summary on stdout, nothing else
    assert summary["mode"] == "vio" and summary["backend"] == "gtsam"
    assert summary["frontend"] == frontend and summary["imu_bias"] == "learned"
    assert summary["init"]["kind"] == "static" and summary["reinitialisations"] == 0
    n = summary["tracking"]["frames"]
    traj = read_tum(out / "trajectory.txt")
    assert len(traj) == n == 66  # every frame, the ones before initialisation too
    assert 0 <= summary["ate_rmse_se3_m"] < 0.1  # metric: no scale alignment
    assert summary["fps"] > 0 and summary["peak_rss_mb"] > 100
    rows = (out / "keyframes.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,frame,px") and len(rows) > 10
    assert (out / "config.yaml").read_text().startswith("# ")
    assert (out / "trajectory.png").stat().st_size > 10_000
    human = p.stderr.strip().splitlines()[-5:]  # the short report, after the progress
    assert [ln.split()[0] for ln in human] == ["sequence", "init", "ATE", "speed", "outputs"]
    assert f"SE(3) {summary['ate_rmse_se3_m']:.4f} m" in human[2]
    assert "from the initialisation on" in human[2] and "scale error" in human[2]
    assert "trajectory.txt" in human[4] and "summary.json" in human[4]
    se3, after = summary["metrics"]["ate_se3"], summary["metrics"]["ate_se3_from_init"]
    assert after["n"] <= se3["n"] and after["rmse"] >= 0


def test_run_sequence_vo_mode_keeps_visual_odometry(short_seq: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--mode", "vo",
              "--start", "40", "--max-frames", "25", "--out", str(out), "--no-progress",
              "--threads", "1"])
    assert p.returncode == 0, p.stderr
    assert len(p.stdout.strip().splitlines()) == 4  # no summary dump: four short lines
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "vo" and summary["tracking"]["frames"] == 25
    assert len(read_tum(out / "trajectory.txt")) == 25
    ate = summary["metrics"]["ate_sim3"]
    assert ate["n"] == 25 and 0 <= ate["rmse"] < 0.05
    # the same trajectory as the library's visual odometry with its own defaults (VO keeps
    # its keyframing: the VIO config's gap of 3 must not leak into it)
    from avio.data import open_sequence
    from avio.vio.run import make_frontend, run_visual_odometry
    from avio.vio.visual_odometry import VoConfig

    with open_sequence(short_seq, start=40) as seq:
        fe = make_frontend("learned")  # no edge reuse by default
        ref = run_visual_odometry(seq, fe, VoConfig(), 25, progress=False)
    assert np.allclose(read_tum(out / "trajectory.txt").p_wb, ref["p_wb"], atol=1e-6)


def test_run_sequence_config_file_is_validated(short_seq: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("backend: gtsam\ntracking:\n  patchs_per_frame: 10\n")
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--config", str(bad),
              "--out", str(tmp_path / "o")])
    assert p.returncode == 2
    assert p.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "patchs_per_frame" in p.stderr and "Traceback" not in p.stderr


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
    assert "median ATE Sim(3) of 3" in p.stderr


def test_eval_odometry_labels_keep_same_named_sequences_apart(tmp_path: Path) -> None:
    """One sequence rendered at two sizes (same folder name) gives two labels, two files."""
    labels = load_script("eval_odometry").sequence_labels(
        [str(tmp_path / "s376" / "room"), str(tmp_path / "s752" / "room"),
         str(tmp_path / "s752" / "hall")])
    assert list(labels.values()) == ["s376/room", "s752/room", "hall"]


def test_run_sequence_learn_adapts_the_refiner_and_keeps_the_network(short_seq: Path,
                                                                     tmp_path: Path) -> None:
    """--learn visual,imu with the default schedule, the gate off: the refiner after the
    network learns (its weights written), the network itself is not touched (no adapted copy
    of it)."""
    from avio.learning.refiner import PhotometricRefiner

    out = tmp_path / "learn"
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--out", str(out),
              "--no-progress", "--threads", "1", "--learn", "visual,imu", "--no-gate"])
    assert p.returncode == 0, p.stderr
    learned = json.loads((out / "summary.json").read_text())["learning"]
    assert learned["modules"] == ["imu", "visual"] and learned["learned"]["visual_steps"] > 0
    assert learned["gate"] is None
    ref = PhotometricRefiner.load(out / "refiner_adapted.safetensors")
    assert float(ref.bias.detach()) != -3.0  # it moved from where it began
    assert not (out / "frontend_adapted.safetensors").exists()
    assert (out / "bias_adapted.safetensors").is_file()


def test_run_sequence_learn_gate_decides_what_is_exported(short_seq: Path, tmp_path: Path
                                                          ) -> None:
    """--learn with the gate (the default): frozen passes before and after learning are
    compared on the held-out frames; the weights are written only if the learned system won
    there by the margin, and a stale file from an earlier run does not survive a refusal."""
    from avio.learning.gate import GateConfig

    out = tmp_path / "gated"
    out.mkdir()
    (out / "refiner_adapted.safetensors").write_bytes(b"stale")
    p = _run(["scripts/run_sequence.py", "--data", str(short_seq), "--out", str(out),
              "--no-progress", "--threads", "1", "--learn", "visual"])
    assert p.returncode == 0, p.stderr
    gate = json.loads((out / "summary.json").read_text())["learning"]["gate"]
    before, after = gate["criterion_before_px"], gate["criterion_after_px"]
    assert gate["keep"] == (np.isfinite(after) and (not np.isfinite(before) or
                                                    after < (1 - GateConfig().margin) * before))
    written = out / "refiner_adapted.safetensors"
    assert written.is_file() == gate["keep"]
    if gate["keep"]:
        assert written.read_bytes() != b"stale"
