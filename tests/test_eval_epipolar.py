"""Epipolar distances under known poses: zero for true matches, exact for a pixel offset across
the line, and the summary's frame-time and baseline filters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avio.data.sequence import open_sequence
from avio.data.types import GroundTruth
from avio.errors import ArgumentError
from avio.eval.epipolar import depth_targets, epipolar_distances, epipolar_summary, pair_epipolar
from avio.frontend.edges import EdgeSet, PatchSet
from avio.frontend.oracle import OracleFrontend
from avio.geometry.projection import reproject

K = np.array([[460.0, 0.0, 370.0], [0.0, 455.0, 245.0], [0.0, 0.0, 1.0]])


def _project(R_wc: np.ndarray, p_wc: np.ndarray, X: np.ndarray) -> np.ndarray:
    x = (X - p_wc) @ R_wc  # world -> camera: R_wc^T (X - p)
    uv = x @ K.T
    return uv[:, :2] / uv[:, 2:]


def _look(rotvec: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return Rotation.from_rotvec(rotvec).as_matrix(), centre


vec3 = st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3).map(np.array)


@settings(max_examples=50, deadline=None)
@given(vec3, vec3, vec3, st.floats(0.1, 1.0), st.floats(-4.0, 4.0), st.integers(0, 2**31 - 1))
def test_true_matches_lie_on_the_line_and_offsets_measure_exactly(
        r1: np.ndarray, r2: np.ndarray, c2: np.ndarray, base: float, shift: float,
        seed: int) -> None:
    rng = np.random.default_rng(seed)
    R1, p1 = _look(r1, np.zeros(3))
    assume(np.linalg.norm(c2) > 0.01)
    R2, p2 = _look(r2, c2 / np.linalg.norm(c2) * base)
    X = rng.uniform([-2, -2, 3], [2, 2, 8], (20, 3))  # in front of both cameras
    u1, u2 = _project(R1, p1, X), _project(R2, p2, X)
    n = len(X)
    args = (np.repeat(R1[None], n, 0), np.repeat(p1[None], n, 0),
            np.repeat(R2[None], n, 0), np.repeat(p2[None], n, 0), K)
    np.testing.assert_allclose(epipolar_distances(u1, u2, *args), 0.0, atol=1e-6)
    # move each target by `shift` pixels along the normal of its epipolar line
    other = _project(R2, p2, p1[None] + (X - p1) * 2.0)  # a second point on the same line
    d = other - u2
    normal = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(epipolar_distances(u1, u2 + shift * normal, *args), abs(shift),
                               atol=1e-6)


def _straight_line_groundtruth() -> GroundTruth:
    t = np.arange(0, 2_000_000_001, 5_000_000, dtype=np.int64)  # 2 s at 200 Hz
    p = np.stack([t * 1e-9, np.zeros_like(t, float), np.zeros_like(t, float)], 1)  # 1 m/s
    return GroundTruth(t, p, np.repeat(np.eye(3)[None], len(t), 0))


def test_summary_drops_short_baselines_and_frames_outside_the_groundtruth() -> None:
    gt = _straight_line_groundtruth()
    frame_t = np.array([0.0, 0.02, 0.5, 1.0, 2.5]) * 1e9  # frame 4 lies after the ground truth
    frame_t = frame_t.astype(np.int64)
    rng = np.random.default_rng(0)
    X = rng.uniform([-2, -2, 3], [2, 2, 8], (10, 3))
    R = np.eye(3)

    def cam(k: int) -> np.ndarray:
        return np.array([frame_t[k] * 1e-9, 0.0, 0.0])

    rows = []
    for s, d, err in [(0, 2, 0.0), (0, 3, 2.0), (0, 1, 5.0), (1, 4, 9.0)]:
        u1 = _project(R, cam(s), X)
        u2 = _project(R, cam(d), X) if d < 4 else u1
        u2 = u2 + np.array([0.0, err])  # motion along x: epipolar lines are horizontal
        rows.append((s, d, u1, u2))
    log = {"at_id": np.concatenate([np.full(10, d) for _, d, _, _ in rows]),
           "src_id": np.concatenate([np.full(10, s) for s, _, _, _ in rows]),
           "dst_id": np.concatenate([np.full(10, d) for _, d, _, _ in rows]),
           "src_uv": np.concatenate([r[2] for r in rows]),
           "dst_uv": np.concatenate([r[3] for r in rows]),
           "confidence": np.concatenate([np.full(10, c) for c in (0.9, 0.4, 0.5, 0.5)])}
    out = epipolar_summary(log, frame_t, gt, K, np.eye(4), "gt.csv", min_baseline_m=0.05)
    # pair (0,1) is 2 cm apart, pair (1,4) has frame 4 outside the ground truth: both left out
    assert out["matches"] == 40 and out["matches_used"] == 20
    assert abs(out["median_px"] - 1.0) < 1e-6  # median of ten 0 px and ten 2 px errors
    assert abs(out["mean_px"] - 1.0) < 1e-6 and out["within_1px"] == 0.5
    assert out["within_3px"] == 1.0
    assert out["confidence_error_spearman"] < -0.9  # the confident half is the exact half
    assert out["fresh"]["matches_used"] == 20  # every match here went into its tracked frame


def test_summary_without_usable_matches_says_so() -> None:
    gt = _straight_line_groundtruth()
    log = {k: np.zeros((0, 2) if k.endswith("uv") else 0)
           for k in ("at_id", "src_id", "dst_id", "src_uv", "dst_uv", "confidence")}
    out = epipolar_summary(log, np.array([0, 10], dtype=np.int64), gt, K, np.eye(4), "gt.csv")
    assert out["matches"] == 0 and out["matches_used"] == 0 and "median_px" not in out


@pytest.fixture
def moving(room_4s: Path) -> Path:
    """The session's 4 s EuRoC-like room (conftest)."""
    return room_4s


class _Echo(OracleFrontend):
    """Returns every start as its match: the front end the two-frame check must not reward."""

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        exact = super().predict(patches, edge_patch, edge_dst, init_uv)
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, init_uv.clone(), exact.confidence)


class _Along(OracleFrontend):
    """Moves every exact match ``shift`` px along its epipolar line (toward the image of the
    source ray's far end): an error the epipolar distance cannot see."""

    def __init__(self, seq: object, shift: float) -> None:
        super().__init__(seq)
        self.shift = shift

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        exact = super().predict(patches, edge_patch, edge_dst, init_uv)
        far = torch.full((len(edge_patch),), 1e-6, dtype=torch.float64)
        end, _ = reproject(self.R, self.t, self.T_bc, self.K, patches.uv[edge_patch].double(),
                           far, patches.frame[edge_patch], edge_dst)
        d = end - exact.target_uv.double()
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return EdgeSet(patches, edge_patch, edge_dst, init_uv,
                       (exact.target_uv + self.shift * d).to(init_uv.dtype), exact.confidence)


def test_pair_check_scores_exact_matches_near_zero_and_echoes_high(moving: Path) -> None:
    """Exact matches lie on their epipolar lines; a front end that returns its (zero-flow)
    start is far off them, whatever its confidence."""
    with open_sequence(moving, start=40) as seq:
        kw = {"gaps": (1, 4), "stride": 8, "patches": 24, "calls": 2}
        exact = pair_epipolar(seq, OracleFrontend(seq), **kw)
        echo = pair_epipolar(seq, _Echo(seq), **kw)
    for g in ("1", "4"):
        assert exact["gaps"][g]["matches_used"] > 50
        assert exact["gaps"][g]["median_px"] < 0.05
        assert echo["gaps"][g]["median_px"] > 10 * max(exact["gaps"][g]["median_px"], 0.05)
    assert echo["gaps"]["4"]["median_px"] > echo["gaps"]["1"]["median_px"]  # more motion


@settings(max_examples=50, deadline=None)
@given(vec3, vec3, vec3, st.integers(0, 2**31 - 1))
def test_depth_targets_are_the_projections_of_the_true_points(
        r1: np.ndarray, r2: np.ndarray, c2: np.ndarray, seed: int) -> None:
    """A flat wall seen by two cameras: the target of each source pixel is where its 3-D point
    projects; a point behind a nearer surface in the target frame is not visible."""
    rng = np.random.default_rng(seed)
    R1, p1 = _look(r1 * 0.2, np.zeros(3))
    R2, p2 = _look(r2 * 0.2, c2)
    h, w = 480, 740
    uv = rng.uniform([20, 20], [w - 20, h - 20], (30, 2))
    z = float(np.float32(rng.uniform(2.0, 6.0)))  # exactly what the float32 map stores
    depth_src = np.full((h, w), z, dtype=np.float32)  # every pixel at depth z (a fronto wall)
    ray = np.concatenate([np.rint(uv), np.ones((len(uv), 1))], 1) @ np.linalg.inv(K).T
    X = (ray * z) @ R1.T + p1
    x2 = (X - p2) @ R2
    expect = _project(R2, p2, X)
    vis_expect = (x2[:, 2] > 0) & (expect[:, 0] >= 0) & (expect[:, 1] >= 0) & \
        (expect[:, 0] <= w - 1) & (expect[:, 1] <= h - 1)
    assume(vis_expect.sum() > 3)
    depth_dst = np.zeros((h, w), dtype=np.float32)
    for (u, v), d, ok in zip(expect, x2[:, 2], vis_expect, strict=True):
        if ok:
            depth_dst[int(round(v)), int(round(u))] = d
    target, visible = depth_targets(depth_src, depth_dst, np.rint(uv), R1, p1, R2, p2, K)
    np.testing.assert_array_equal(visible, vis_expect)
    np.testing.assert_allclose(target[visible], expect[visible], atol=1e-6)
    first = np.flatnonzero(visible)[0]  # something nearer in front of the first point
    u, v = np.rint(expect[first]).astype(int)
    depth_dst[v, u] = 0.5 * x2[first, 2]
    assert not depth_targets(depth_src, depth_dst, np.rint(uv), R1, p1, R2, p2, K)[1][first]


def test_pair_check_measures_the_full_error_where_there_is_depth(moving: Path) -> None:
    """On a sequence with depth: exact matches have no 2-D error either; a front end that
    returns its start has a 2-D error at least its epipolar one, and one moved along the
    epipolar line by 2 px scores near 0 across it and near 2 px in full."""
    kw = {"gaps": (1, 4), "stride": 8, "patches": 24, "calls": 1}
    with open_sequence(moving, start=40) as seq:
        assert seq.has_depth
        exact = pair_epipolar(seq, OracleFrontend(seq), **kw)
        echo = pair_epipolar(seq, _Echo(seq), **kw)
        along = pair_epipolar(seq, _Along(seq, 2.0), **kw)
    for g in ("1", "4"):
        assert exact["gaps"][g]["full"]["matches_used"] > 40
        assert exact["gaps"][g]["full"]["median_px"] < 0.05
        assert echo["gaps"][g]["full"]["median_px"] >= echo["gaps"][g]["median_px"]
        assert along["gaps"][g]["median_px"] < 0.05
        assert along["gaps"][g]["full"]["median_px"] == pytest.approx(2.0, abs=0.1)


def test_pair_check_reads_only_the_first_max_frames(moving: Path) -> None:
    """With ``max_frames`` (an ablation limited to the sequence's start) no later frame is
    read, and the check counts fewer matches than over the whole sequence."""
    seen: list[int] = []

    class Recording(OracleFrontend):
        def add_frame(self, frame_id: int, image: np.ndarray) -> None:
            seen.append(int(frame_id))
            super().add_frame(frame_id, image)

    kw = {"gaps": (1, 4), "stride": 8, "patches": 12, "calls": 1}
    with open_sequence(moving, start=40) as seq:
        n = len(seq)
        part = pair_epipolar(seq, Recording(seq), max_frames=30, **kw)
        assert seen and max(seen) < 30
        whole = pair_epipolar(seq, Recording(seq), **kw)
        assert max(seen) > 30 and n > 30
        with pytest.raises(ArgumentError, match="max_frames"):
            pair_epipolar(seq, Recording(seq), max_frames=0)
    assert 0 < part["gaps"]["1"]["matches_used"] < whole["gaps"]["1"]["matches_used"]


def test_pair_check_refuses_a_sequence_without_ground_truth(moving: Path) -> None:
    with open_sequence(moving) as seq:
        frontend = OracleFrontend(seq)
        with pytest.raises(ArgumentError, match=">= 1"):
            pair_epipolar(seq, frontend, gaps=())
        seq.groundtruth = None
        with pytest.raises(ArgumentError, match="no ground truth"):
            pair_epipolar(seq, frontend)
