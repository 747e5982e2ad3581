"""Every entry point answers a missing input with one clear line and exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SLOW = pytest.mark.slow  # the scripts that load torch take 5-15 s each to start


@pytest.mark.parametrize("argv", [
    pytest.param(["run_sequence.py", "--data", "{bad}"], marks=SLOW),
    ["inspect_sequence.py", "{bad}", "--json"],
    pytest.param(["imu_eval.py", "--data", "{bad}", "--json", "{tmp}/x.json"], marks=SLOW),
    pytest.param(["compare_solvers.py", "--data", "{bad}", "--json", "{tmp}/x.json"], marks=SLOW),
    pytest.param(["eval_frontend.py", "--data", "{bad}"], marks=SLOW),
    pytest.param(["pretrain.py", "--data", "{bad}", "--out", "{tmp}/run"], marks=SLOW),
    pytest.param(["eval_odometry.py", "--data", "{bad}", "--out", "{tmp}/tr"], marks=SLOW),
    pytest.param(["run_sequence.py", "--data", "{bad}", "--frontend", "klt"], marks=SLOW),
    pytest.param(["distill_frontend.py", "--teacher", "{bad}", "--out", "{tmp}/d"], marks=SLOW),
    pytest.param(["ceilings.py", "--data", "{bad}", "--out", "{tmp}/c"], marks=SLOW),
])
def test_missing_input_is_a_clear_error(tmp_path: Path, argv: list[str]) -> None:
    bad = tmp_path / "no_such_sequence"
    args = [a.format(bad=bad, tmp=tmp_path) for a in argv]
    p = subprocess.run([sys.executable, f"scripts/{args[0]}", *args[1:]], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert str(bad) in p.stderr
