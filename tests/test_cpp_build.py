"""The top-level CMakeLists builds the kernels standalone and its ctest suite passes."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_standalone_cmake_build_and_ctest(tmp_path: Path) -> None:
    if shutil.which("cmake") is None:
        pytest.skip("cmake not installed")
    build = tmp_path / "build"
    cfg = subprocess.run(
        ["cmake", "-S", str(REPO), "-B", str(build), f"-DPython_EXECUTABLE={sys.executable}",
         "-DAVIO_COPY_MODULE_TO_SOURCE=OFF"],
        capture_output=True, text=True,
    )
    assert cfg.returncode == 0, cfg.stdout + cfg.stderr
    bld = subprocess.run(["cmake", "--build", str(build), "-j2"], capture_output=True, text=True)
    assert bld.returncode == 0, bld.stdout + bld.stderr
    test = subprocess.run(["ctest", "--output-on-failure"], cwd=build, capture_output=True,
                          text=True)
    assert test.returncode == 0, test.stdout + test.stderr
    assert "tests passed" in test.stdout
