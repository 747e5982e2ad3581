"""scripts/inspect_sequence.py: JSON facts of the real excerpt, readable text, clean errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.asl import make_asl

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "inspect_sequence.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], cwd=REPO, capture_output=True, text=True, timeout=600
    )


def test_mh01_json(mh01: Path) -> None:
    out = run(str(mh01), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["frames"] == 600
    assert info["camera_hz"] == pytest.approx(20.0, abs=1e-3)
    assert info["imu_hz"] == pytest.approx(200.0, abs=1e-2)
    assert info["resolution"] == [752, 480]
    assert info["camera_model"] == "pinhole-radtan"
    assert info["has_groundtruth"] is True
    assert info["duration_s"] == pytest.approx(29.95, abs=1e-3)
    assert 4.0 < info["path_length_m"] < 8.0


def test_readable_summary_resize_and_external_groundtruth(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=5, groundtruth=False)
    tum = tmp_path / "gt.txt"
    tum.write_text("".join(f"{1403636584.7 + 0.01 * k:.3f} {0.1 * k} 0 0 0 0 0 1\n"
                           for k in range(40)))  # fmt: skip
    out = run(str(root), "--groundtruth", str(tum), "--resize", "32x24")
    assert out.returncode == 0, out.stderr
    assert "frames       5 over 0.20 s" in out.stdout
    assert "-> pinhole 32x24" in out.stdout and "path length" in out.stdout
    info = json.loads(run(str(root), "--json", "--resize", "32x24").stdout)
    assert info["resolution"] == [32, 24] and info["raw_resolution"] == [64, 48]
    assert info["has_groundtruth"] is False and info["path_length_m"] is None


def test_errors_exit_2_with_the_file_named(tmp_path: Path) -> None:
    root = make_asl(tmp_path / "s", n_frames=3)
    (root / "mav0" / "cam0" / "sensor.yaml").unlink()
    out = run(str(root), "--json")
    assert out.returncode == 2 and out.stdout == ""
    assert "sensor.yaml" in out.stderr and "not found" in out.stderr
    assert "Traceback" not in out.stderr
