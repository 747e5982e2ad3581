"""Shared pytest fixtures: the real-data folders, skipped cleanly when absent.

Helpers that tests import (paths, ``load_script``, ``require``, builders of test data) live in
``tests/helpers/``; tests never import each other or this file.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see scripts/_bootstrap.py

import pytest
from helpers import EUROC_IMU_GT, EUROC_MH01, require
from hypothesis import settings

# No per-example wall-clock deadline: machines here differ in speed by 3x (tests/README rule:
# no test waits on the wall clock).
settings.register_profile("avio", deadline=None)
settings.load_profile("avio")


def _present_devices() -> list:
    """``cpu`` always, ``cuda`` as a parameter that skips (with the reason) where torch sees no
    CUDA device: the device tests run on every device present."""
    import torch

    cuda = pytest.param("cuda", marks=pytest.mark.skipif(
        not torch.cuda.is_available(), reason=f"no CUDA device (torch {torch.__version__})"))
    return ["cpu", cuda]


@pytest.fixture(params=_present_devices())
def device(request: pytest.FixtureRequest) -> str:
    """Each torch device present here (tests/test_devices.py; cuda skips without one)."""
    return request.param


@pytest.fixture
def mh01() -> Path:
    return require(EUROC_MH01)


@pytest.fixture
def imu_gt_root() -> Path:
    return require(EUROC_IMU_GT)


@pytest.fixture(scope="session")
def room_4s(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 s of the EuRoC-like room at 376x240 with depth (at rest for ~1.8 s, then a 0.78 m
    path), rendered once per session; tests only read it."""
    from avio.data.synthetic import generate_sequence

    out = tmp_path_factory.mktemp("room_4s") / "room"
    generate_sequence(out, "euroc_like", 4.0, seed=21, progress=False, width=376, height=240)
    return out
