"""Weight averaging: exact means, lineage counted once, clear errors on mismatched files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from avio.errors import ConfigError, WeightsError
from avio.learning.checkpoint import export_weights, load_frontend, read_metadata
from avio.learning.frontend_net import FrontendConfig, FrontendNet
from avio.learning.weight_average import average_frontends, average_lineage

TINY = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 4, 100)
ROOT = Path(__file__).resolve().parents[1]


def _files(tmp_path: Path) -> list[Path]:
    """Two tiny nets: a parent with two phases and a child fine-tuned from it."""
    torch.manual_seed(0)
    a, b = FrontendNet(TINY), FrontendNet(TINY)
    pa, pb = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    p1 = {"name": "phase1", "steps": 10, "wall_seconds": 5.0}
    p2 = {"name": "phase2", "steps": 20, "wall_seconds": 7.0}
    p3 = {"name": "phase3", "steps": 30, "wall_seconds": 9.0}
    export_weights(a, pa, {"phase_name": "phase2", "phases": [p1, p2]})
    export_weights(b, pb, {"phase_name": "phase3", "phases": [p1, p2, p3]})
    return [pa, pb]


def test_average_is_the_tensor_mean(tmp_path: Path) -> None:
    pa, pb = _files(tmp_path)
    avg = average_frontends([pa, pb]).state_dict()
    sa, sb = load_frontend(pa).state_dict(), load_frontend(pb).state_dict()
    differs = 0
    for k, v in avg.items():
        if v.is_floating_point():
            torch.testing.assert_close(v, (sa[k] + sb[k]) / 2, rtol=0, atol=1e-7)
            differs += int(not torch.equal(sa[k], sb[k]))
        else:
            assert torch.equal(v, sa[k]), k
    assert differs > 0  # the two inputs really differ, so the check above means something


def test_lineage_counts_shared_phases_once(tmp_path: Path) -> None:
    info = average_lineage(_files(tmp_path), "soup")
    assert [ph["name"] for ph in info["phases"]] == ["phase1", "phase2", "phase3", "soup"]
    assert info["total_steps"] == 60 and info["total_wall_seconds"] == 21.0
    assert info["averaged"] == ["phase2", "phase3"]


def test_mismatched_config_names_the_file(tmp_path: Path) -> None:
    pa, _ = _files(tmp_path)
    other = tmp_path / "other.safetensors"
    cfg = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 5, 100)
    export_weights(FrontendNet(cfg), other, {})
    with pytest.raises(WeightsError, match="other.safetensors"):
        average_frontends([pa, other])
    with pytest.raises(ConfigError, match="at least two"):
        average_frontends([pa])


@pytest.mark.slow
def test_script_writes_loadable_file(tmp_path: Path) -> None:
    pa, pb = _files(tmp_path)
    out = tmp_path / "soup.safetensors"
    cmd = [sys.executable, str(ROOT / "scripts" / "average_weights.py"), str(pa), str(pb),
           "--out", str(out), "--phase-name", "soup"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    assert read_metadata(out)["phase_name"] == "soup" and (tmp_path / "soup.json").is_file()
    load_frontend(out)
    bad = subprocess.run(cmd[:2] + [str(tmp_path / "missing.safetensors"), str(pb),
                                    "--out", str(out)], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "missing.safetensors" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_file_without_phases_counts_as_one(tmp_path: Path) -> None:
    pa, _ = _files(tmp_path)
    old = tmp_path / "old.safetensors"
    export_weights(FrontendNet(TINY), old, {"steps": 5, "wall_seconds": 2.0})
    info = average_lineage([old, pa], "soup")
    assert [ph["name"] for ph in info["phases"]] == ["phase 1", "phase1", "phase2", "soup"]
    assert info["total_steps"] == 35 and info["total_wall_seconds"] == 14.0
