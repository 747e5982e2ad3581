"""Shared test helpers (not tests): where the real data lives, skips when it is absent, loading
a script as a module. Builders of test data: ``helpers.asl`` (small ASL folders),
``helpers.plane`` (a rendered plane sequence with depth), ``helpers.trajectories``. Benchmark and
solver windows come from the package: ``avio.eval.synthetic_windows``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = Path(os.environ.get("AVIO_SHARED_DATA", REPO.parent / "shared" / "data"))
EUROC_MH01 = SHARED_DATA / "euroc" / "MH_01_easy_frames_100-699"
EUROC_V101_STATIC = SHARED_DATA / "euroc" / "V1_01_easy_static_95"
EUROC_IMU_GT = SHARED_DATA / "euroc_imu_gt"


def load_script(name: str) -> ModuleType:
    """Import ``scripts/<name>.py`` as a module (its ``_bootstrap`` import needs scripts/)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(REPO / "scripts"))
    return mod


def require(path: Path) -> Path:
    """Skip the calling test cleanly when a real-data folder is not on this machine."""
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path
