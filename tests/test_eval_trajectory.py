"""TUM trajectory files: exact round trip, atomic write, clear errors."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avio.errors import DataError
from avio.eval.trajectory import read_tum, write_tum


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**32 - 1), st.integers(0, 2 * 10**18))
def test_round_trip(n: int, seed: int, t0: int) -> None:
    rng = np.random.default_rng(seed)
    t = t0 + np.cumsum(rng.integers(1, 10**8, n)).astype(np.int64)
    p = rng.normal(size=(n, 3)) * 10
    R = Rotation.random(n, random_state=seed).as_matrix().reshape(n, 3, 3)
    with tempfile.TemporaryDirectory() as d:
        path = write_tum(Path(d) / "sub" / "traj.txt", t, p, R)
        back = read_tum(path)
        assert [x.name for x in Path(d, "sub").iterdir()] == ["traj.txt"]  # no temp file left
    np.testing.assert_array_equal(back.t_ns, t)  # nanoseconds exact
    np.testing.assert_allclose(back.p_wb, p, atol=1e-9)
    np.testing.assert_allclose(back.R_wb, R, atol=1e-8)


def test_format_is_tum(tmp_path: Path) -> None:
    R = Rotation.from_euler("z", 90, degrees=True).as_matrix()[None]
    write_tum(tmp_path / "t.txt", np.array([1_500_000_000_250_000_000]), np.array([[1.0, 2, 3]]), R)
    line = (tmp_path / "t.txt").read_text().splitlines()[1].split()
    assert line[0] == "1500000000.250000000"
    np.testing.assert_allclose([float(x) for x in line[1:]],
                               [1, 2, 3, 0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)  # fmt: skip


def test_reads_other_tools_files(tmp_path: Path) -> None:
    p = tmp_path / "evo.txt"
    p.write_text("# comment\n1.5 0 0 0 0 0 0 1\n1.6e0 1 0 0 0 0 1 0\n")
    tr = read_tum(p)
    assert tr.t_ns.tolist() == [1_500_000_000, 1_600_000_000]
    np.testing.assert_allclose(
        tr.R_wb[1], np.diag([-1.0, -1.0, 1.0]), atol=1e-12
    )  # qz=1: z half turn


@pytest.mark.parametrize(
    ("text", "message"),
    [("1 2 3\n", "expected 8"), ("1 0 0 0 0 0 0 x\n", "non-numeric"), ("", "no poses"),
     ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "not increasing"), ("1 0 0 0 0 0 0 0\n", "zero quat")],
)  # fmt: skip
def test_bad_files(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(DataError, match=message) as info:
        read_tum(p)
    assert info.value.path == p


def test_write_rejects_mismatched_arrays(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_tum(tmp_path / "x.txt", np.arange(3), np.zeros((2, 3)), np.tile(np.eye(3), (3, 1, 1)))
    assert not (tmp_path / "x.txt").exists()
