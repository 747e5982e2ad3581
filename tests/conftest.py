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


@pytest.fixture
def mh01() -> Path:
    return require(EUROC_MH01)


@pytest.fixture
def imu_gt_root() -> Path:
    return require(EUROC_IMU_GT)
