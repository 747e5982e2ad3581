"""scripts/compare_solvers.py end to end on a few small windows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from avio.backend.window import save_window
from avio.data.csv_io import read_groundtruth
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window, windows_from_sequence

REPO = Path(__file__).resolve().parents[1]
KEYS = ["windows", "max_trans_diff_m", "max_rot_diff_rad", "max_vel_diff_mps", "max_bias_diff",
        "max_invdepth_rel_diff", "gtsam_ms_median", "torch_ms_median",
        "torch_backward_ms_median", "gtsam_final_cost", "torch_final_cost"]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "scripts/compare_solvers.py", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
@pytest.mark.parametrize("extra", [["--mode", "learned", "--marginalized"],
                                   ["--mode", "random_walk"]])
def test_script_writes_summary_with_small_differences(tmp_path: Path, extra: list[str]) -> None:
    out = tmp_path / "cmp.json"
    p = _run("--synthetic", "--windows", "2", "--preset", "tiny", "--json", str(out), *extra)
    assert p.returncode == 0, p.stderr
    s = json.loads(out.read_text())
    assert all(k in s for k in KEYS)
    assert s["windows"] == 2 and len(s["gtsam_final_cost"]) == 2
    for k in KEYS[1:6]:
        assert s[k] < 1e-6, (k, s[k])
    assert s["gtsam_ms_median"] > 0 and s["torch_backward_ms_median"] > 0


@pytest.mark.slow
def test_script_reads_recorded_windows_and_rejects_bad_files(tmp_path: Path) -> None:
    files = []
    for seed in (0, 1):
        f = tmp_path / f"w{seed}.npz"
        save_window(make_synthetic_window(seed, WindowPreset(4, 4, 2)), f)
        files.append(str(f))
    out = tmp_path / "cmp.json"
    p = _run("--window", *files, "--json", str(out), "--mode", "visual")
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["windows"] == 2
    p = _run("--data", str(tmp_path), "--json", str(out))
    assert p.returncode == 2 and "not an ASL sequence" in p.stderr
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"junk")
    p = _run("--window", str(bad), "--json", str(out))
    assert p.returncode == 2 and "bad.npz" in p.stderr


@pytest.mark.slow
@pytest.mark.realdata
def test_script_on_a_real_sequence(tmp_path: Path, mh01: Path) -> None:
    out = tmp_path / "mh01.json"
    p = _run("--data", str(mh01), "--windows", "2", "--preset", "tiny", "--marginalized",
             "--json", str(out))
    assert p.returncode == 0, p.stderr
    s = json.loads(out.read_text())
    assert s["windows"] == 2
    for k in KEYS[1:6]:
        assert s[k] < 1e-6, (k, s[k])


def test_windows_follow_the_sequence_ground_truth(mh01: Path) -> None:
    ws = windows_from_sequence(mh01, 2, WindowPreset(4, 4, 2))
    gt = read_groundtruth(mh01 / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    for w in ws:
        w.validate()
        idx = np.searchsorted(gt.t_ns, w.t_ns)
        # the start is the ground truth perturbed by a few centimetres
        assert np.abs(w.t_wb - gt.p_wb[idx]).max() < 0.2
        assert np.diff(w.t_ns).min() > 0
        np.testing.assert_allclose(w.imu_dt[w.imu_mask].sum() / (w.n_frames - 1),
                                   np.diff(w.t_ns).mean() * 1e-9, rtol=1e-9)
