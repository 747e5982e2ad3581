"""How much of its start's error a match keeps along the epipolar line: exact on made-up
geometry, and measured through a real tracking run with a front end that keeps a known share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.sequence import open_sequence
from avio.errors import ArgumentError
from avio.eval.anchoring import along_epipolar, anchoring_stats, start_anchoring
from avio.frontend.edges import EdgeSet, PatchSet
from avio.frontend.oracle import OracleFrontend
from avio.vio.run import run_visual_inertial


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_the_kept_share_is_the_slope_of_the_match_error_along_the_line(
        share: float, seed: int) -> None:
    """Starts off the truth along and across the line; matches keep ``share`` of the along
    part and some error of their own across it: the statistic recovers ``share`` exactly."""
    rng = np.random.default_rng(seed)
    n = 200
    true_uv = rng.uniform(0, 500, (n, 2))
    inf_uv = true_uv + rng.uniform(2, 40, (n, 1)) * _unit(rng.normal(size=(n, 2)))
    u = _unit(true_uv - inf_uv)
    across = np.stack([-u[:, 1], u[:, 0]], 1)
    a, b = rng.normal(0, 1.5, n), rng.normal(0, 1.5, n)
    start = true_uv + a[:, None] * u + b[:, None] * across
    match = true_uv + share * a[:, None] * u + rng.normal(0, 0.5, (n, 1)) * across
    s_err, m_err, parallax = along_epipolar(start, match, true_uv, inf_uv)
    np.testing.assert_allclose(s_err, a, atol=1e-9)
    np.testing.assert_allclose(parallax, np.linalg.norm(true_uv - inf_uv, axis=1), atol=1e-9)
    stats = anchoring_stats(s_err, m_err)
    assert stats["matches_used"] == n
    assert abs(stats["kept_share"] - share) < 1e-9
    assert abs(stats["start_along_mean_px"] - a.mean()) < 1e-9


def test_without_start_errors_there_is_no_share_to_report() -> None:
    assert anchoring_stats(np.zeros(5), np.ones(5)) == {"matches_used": 5}
    assert anchoring_stats(np.zeros(0), np.zeros(0)) == {"matches_used": 0}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


class _Anchored(OracleFrontend):
    """Exact matches pulled back toward their starts: each keeps ``share`` of its start's
    error (what a predictor that under-corrects does)."""

    def __init__(self, seq: object, share: float) -> None:
        super().__init__(seq)
        self.share = share

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        exact = super().predict(patches, edge_patch, edge_dst, init_uv)
        target = exact.target_uv + self.share * (init_uv - exact.target_uv)
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, target, exact.confidence)


@pytest.mark.parametrize("share", [0.0, 0.5])
def test_a_tracking_run_reports_the_share_its_front_end_keeps(room_4s: Path,
                                                              share: float) -> None:
    """VIO on the tests' room with matches that keep a known share of their starts' error:
    the run's logged matches, scored against the rendered depth, give that share back, for the
    fresh matches (starts from the IMU prediction) and the refined ones alike."""
    with open_sequence(room_4s) as seq:
        res = run_visual_inertial(seq, _Anchored(seq, share), record_edges=True)
        out = start_anchoring(res["edges"], seq.frame_times_ns, seq.groundtruth, seq.camera.K,
                              seq.T_bc, lambda i: seq.frame(i).depth, seq.groundtruth_path)
    assert out["matches_used"] > 500
    assert out["fresh"]["matches_used"] > 50 and out["refined"]["matches_used"] > 50
    for part in (out, out["fresh"], out["refined"]):
        assert abs(part["kept_share"] - share) < 0.02, part


def test_a_log_without_starts_is_refused(room_4s: Path) -> None:
    log = {k: np.zeros((0, 2) if k.endswith("uv") else 0)
           for k in ("at_id", "src_id", "dst_id", "src_uv", "dst_uv", "confidence")}
    with open_sequence(room_4s) as seq, pytest.raises(ArgumentError, match="start_uv"):
        start_anchoring(log, seq.frame_times_ns, seq.groundtruth, seq.camera.K, seq.T_bc,
                        lambda i: seq.frame(i).depth, seq.groundtruth_path)
