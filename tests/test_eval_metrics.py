"""ATE/RPE through evo: invariances of the alignments, recovered scale, known errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.trajectories import spiral, transformed
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.data.csv_io import read_groundtruth
from avio.errors import ConfigError
from avio.eval.metrics import EvaluationError, ate, rpe


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000))
def test_se3_alignment_removes_a_rigid_transform(seed: int) -> None:
    gt = spiral()
    res = ate(*transformed(gt, seed), gt, align="se3")
    assert res["rmse"] < 1e-9 and res["n"] == len(gt) and res["scale"] == 1.0
    assert ate(*transformed(gt, seed), gt, align="none")["rmse"] > 0.1


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.2, 5.0))
def test_sim3_alone_removes_a_similarity_and_recovers_scale(seed: int, s: float) -> None:
    gt = spiral()
    est = transformed(gt, seed, scale=s)
    res = ate(*est, gt, align="sim3")
    assert res["rmse"] < 1e-8
    assert res["scale"] == pytest.approx(1.0 / s, rel=1e-9)
    if abs(s - 1.0) > 0.05:
        assert ate(*est, gt, align="se3")["rmse"] > 0.01


def test_known_offset_gives_known_rmse() -> None:
    gt = spiral()
    # +d / -d alternating along z: zero mean, so rigid alignment cannot absorb it
    d = 0.05
    off = np.zeros_like(gt.p_wb)
    off[:, 2] = d * np.where(np.arange(len(gt)) % 2 == 0, 1.0, -1.0)
    res = ate(gt.t_ns, gt.p_wb + off, gt.R_wb, gt, align="none")
    assert res["rmse"] == pytest.approx(d) and res["max"] == pytest.approx(d)
    se3 = ate(gt.t_ns, gt.p_wb + off, gt.R_wb, gt, align="se3")
    assert se3["rmse"] == pytest.approx(d, rel=1e-3)  # alignment cannot do better
    const = ate(gt.t_ns, gt.p_wb + [0.3, 0.0, -0.4], gt.R_wb, gt, align="none")
    assert const["rmse"] == pytest.approx(0.5) and const["std"] == pytest.approx(0.0, abs=1e-12)


def test_association_by_time_and_subsampled_estimate() -> None:
    gt = spiral()
    est_idx = np.arange(0, len(gt), 7)
    t_est = gt.t_ns[est_idx] + 2_000_000  # 2 ms later: still associated (max 10 ms)
    res = ate(t_est, gt.p_wb[est_idx], None, gt, align="se3")
    assert res["n"] == est_idx.size and res["rmse"] < 1e-9
    with pytest.raises(EvaluationError):
        ate(gt.t_ns + 10**12, gt.p_wb, gt.R_wb, gt)
    with pytest.raises(ConfigError):
        ate(gt.t_ns, gt.p_wb, gt.R_wb, gt, align="umeyama")


def test_rpe() -> None:
    gt = spiral()
    exact = rpe(*transformed(gt, 3), gt, delta=1.0, delta_unit="m")
    assert exact["rmse"] < 1e-9 and exact["pairs"] > 10
    # a translation drift of 1 cm per frame along world x: RPE over 1 frame is 1 cm
    drift = gt.p_wb + np.arange(len(gt))[:, None] * [0.01, 0.0, 0.0]
    res = rpe(gt.t_ns, drift, gt.R_wb, gt, delta=1, delta_unit="frames", align="none")
    assert res["rmse"] == pytest.approx(0.01, rel=1e-9) and res["pairs"] == len(gt) - 1
    rot = rpe(gt.t_ns, gt.p_wb, gt.R_wb, gt, delta=1, delta_unit="frames", relation="rotation_deg")
    assert rot["max"] < 1e-6


def test_real_groundtruth_against_itself(mh01: Path) -> None:
    gt = read_groundtruth(mh01 / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    t, p, R = gt.t_ns[::10], gt.p_wb[::10], gt.R_wb[::10]
    rng = np.random.default_rng(0)
    res = ate(t, p + rng.normal(scale=0.01, size=p.shape), R, gt, align="se3")
    assert res["rmse"] == pytest.approx(0.01 * np.sqrt(3), rel=0.1)
