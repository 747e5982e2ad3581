"""The ceiling front ends and bias: Lucas-Kanade refinement recovers a known sub-pixel shift
and keeps what it cannot refine, true targets equal the oracle's, the ground-truth bias is the
nearest row, and the ceilings table runs, skips finished runs and refuses unknown rows."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers.asl import textured_image

from avio.data.sequence import open_sequence
from avio.data.types import GroundTruth, ImuNoise, ImuSamples
from avio.errors import ArgumentError, ConfigError, GroundTruthError
from avio.eval import ceilings as ceil_mod
from avio.eval.adaptation import AdaptConfig
from avio.eval.ceilings import GroundTruthBias, ceilings
from avio.frontend.ceiling import LucasKanadeTargets, TrueTargets
from avio.frontend.edges import EdgeSet, PatchSet
from avio.frontend.oracle import OracleFrontend
from avio.vio.visual_inertial import VioConfig, VisualInertialOdometry

SHIFT = np.array([1.3, -0.7])


class _Offset:
    """A stub front end: targets = ``truth(start)`` + ``error``, confidence 0.3."""

    name = "stub"
    confidence_power = 2.0
    marker = "delegated"

    def __init__(self, error: tuple[float, float]) -> None:
        self.error = torch.tensor(error, dtype=torch.float64)
        self.frames: list[int] = []

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        self.frames.append(frame_id)

    def remove_frame(self, frame_id: int) -> None:
        self.frames.remove(frame_id)

    def select_patches(self, frame_id: int, n: int, generator: object = None) -> torch.Tensor:
        return torch.zeros(n, 2)

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        target = init_uv + self.error.to(init_uv.dtype)
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, target,
                       torch.full_like(init_uv, 0.3))


def _shifted_pair() -> tuple[np.ndarray, np.ndarray]:
    a = textured_image(240, 160, seed=3)
    M = np.float32([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]]])
    return a, cv2.warpAffine(a, M, (240, 160), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT)


def _edges(n: int = 30) -> tuple[PatchSet, torch.Tensor, torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(0)
    uv = torch.from_numpy(rng.uniform([40, 40], [200, 120], size=(n, 2)))
    patches = PatchSet(torch.zeros(n, dtype=torch.long), uv, torch.ones(n, dtype=torch.float64))
    # start at the true match, so the stub's targets are off by exactly its error
    return patches, torch.arange(n), torch.ones(n, dtype=torch.long), uv + torch.from_numpy(SHIFT)


def _refine(max_move_px: float) -> tuple[LucasKanadeTargets, EdgeSet, torch.Tensor]:
    """The stub's targets (1.8 px off) on the shifted pair, refined; and the true matches."""
    fe = LucasKanadeTargets(_Offset((1.5, -1.0)), window=21, max_move_px=max_move_px)
    for i, image in enumerate(_shifted_pair()):
        fe.add_frame(i, image)
    patches, ep, dst, init = _edges()
    return fe, fe.predict(patches, ep, dst, init), init


def test_lucas_kanade_recovers_a_subpixel_shift_and_keeps_the_confidences() -> None:
    fe, es, init = _refine(4.0)
    err = (es.target_uv - init).norm(dim=-1)
    assert float(err.max()) < 0.1  # the stub's 1.8 px error is gone
    assert torch.equal(es.confidence, torch.full_like(init, 0.3))
    assert fe.name == "stub+lk" and fe.confidence_power == 2.0 and fe.marker == "delegated"
    assert fe.moved_px[-1] == pytest.approx(np.hypot(1.5, 1.0), abs=0.1)
    fe.remove_frame(0)
    assert fe.inner.frames == [1] and list(fe.images) == [1]
    with pytest.raises(ArgumentError, match="frozen"):
        fe.predict_differentiable  # noqa: B018  (learning would bypass the refined targets)


def test_lucas_kanade_keeps_the_target_it_would_move_too_far() -> None:
    _, es, init = _refine(1.0)
    assert torch.allclose(es.target_uv - init, torch.tensor([1.5, -1.0], dtype=torch.float64))


@pytest.mark.parametrize("kw", [{"window": 4}, {"window": 1}, {"levels": -1},
                                {"max_move_px": 0.0}])
def test_lucas_kanade_refuses_bad_settings(kw: dict) -> None:
    with pytest.raises(ArgumentError):
        LucasKanadeTargets(_Offset((0.0, 0.0)), **kw)


@pytest.fixture
def room(room_4s: Path) -> Path:
    """The session's 4 s EuRoC-like room (conftest)."""
    return room_4s


def test_true_targets_are_the_oracles_with_the_inner_confidences(room: Path) -> None:
    with open_sequence(room, start=40) as seq:
        oracle, fe = OracleFrontend(seq), TrueTargets(_Offset((2.0, 2.0)), seq)
        for i in (0, 3):
            image = seq.frame(i).image
            oracle.add_frame(i, image)
            fe.add_frame(i, image)
        uv = oracle.select_patches(0, 20, torch.Generator().manual_seed(0))
        patches = PatchSet(torch.zeros(20, dtype=torch.long), uv,
                           torch.ones(20, dtype=torch.float64))
        ep, dst = torch.arange(20), torch.full((20,), 3, dtype=torch.long)
        es = fe.predict(patches, ep, dst, uv)
        truth = oracle.predict(patches, ep, dst, uv).target_uv
    assert torch.equal(es.target_uv, truth)
    assert float((truth - uv).norm(dim=-1).max()) > 0.5  # the frames do differ
    assert torch.equal(es.confidence, torch.full_like(uv, 0.3))
    with pytest.raises(GroundTruthError):
        with open_sequence(room) as seq:
            TrueTargets(_Offset((0.0, 0.0)), _NoDepth(seq))


class _NoDepth:
    def __init__(self, seq: object) -> None:
        self.groundtruth, self.has_depth, self.path = seq.groundtruth, False, seq.path


def _gt(with_bias: bool = True) -> GroundTruth:
    t = np.arange(0, 10) * 1_000_000_000
    bias = np.arange(30, dtype=np.float64).reshape(10, 3)
    return GroundTruth(t, np.zeros((10, 3)), np.tile(np.eye(3), (10, 1, 1)),
                       bg=-bias if with_bias else None, ba=bias if with_bias else None)


def test_ground_truth_bias_is_the_nearest_row_and_needs_bias_columns() -> None:
    src = GroundTruthBias(_gt(), "gt.csv")
    for end_ns, row in ((3_400_000_000, 3), (3_600_000_000, 4), (20_000_000_000, 9),
                        (0, 0)):
        s = ImuSamples(np.array([end_ns - 5_000_000, end_ns]), np.zeros((2, 3)), np.zeros((2, 3)))
        ba, bg = src(s, np.zeros(3), np.zeros(3))
        assert np.array_equal(ba, _gt().ba[row]) and np.array_equal(bg, _gt().bg[row])
    with pytest.raises(GroundTruthError, match="gt.csv"):
        GroundTruthBias(_gt(with_bias=False), "gt.csv")


def test_a_bias_source_needs_the_learned_bias_mode(room: Path) -> None:
    with open_sequence(room) as seq:
        cam = seq.camera
        with pytest.raises(ConfigError, match="learned"):
            VisualInertialOdometry(OracleFrontend(seq), cam.intrinsics, seq.T_bc,
                                   (cam.width, cam.height), ImuNoise(),
                                   VioConfig(imu_bias="random-walk"),
                                   bias_source=GroundTruthBias(_gt(), "gt.csv"))


def test_ceilings_table_runs_skips_finished_runs_and_refuses_unknown_rows(
        room: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = ("V_PT+I_RW", "V_GT+I_GT")
    doc = ceilings([room], tmp_path, AdaptConfig(), 1, methods=rows)
    name = room.name
    assert sorted(r["method"] for r in doc["runs"]) == sorted(rows)
    exact = doc["summary"][name]["V_GT+I_GT"]
    assert exact["epipolar_median_px"] < 0.01  # the solver saw the true targets
    assert doc["summary"][name]["V_PT+I_RW"]["epipolar_median_px"] > 0.05
    md = (tmp_path / "ceilings.md").read_text()
    assert "| V_GT+I_GT |" in md and "scale" in md
    assert json.loads((tmp_path / "ceilings.json").read_text())["runs"] == doc["runs"]

    def fail(*a: object, **k: object) -> None:
        raise AssertionError("a finished run was tracked again")

    monkeypatch.setattr(ceil_mod, "track_once", fail)
    again = ceilings([room], tmp_path, AdaptConfig(), 1, methods=rows)
    assert again["runs"] == doc["runs"]
    with pytest.raises(ConfigError, match="unknown"):
        ceilings([room], tmp_path, AdaptConfig(), 1, methods=("V_XX",))


def test_normalised_lucas_kanade_finds_the_shift_through_an_exposure_change() -> None:
    """``normalise`` runs LK on contrast-normalised images: a frame 40 % darker does not bias
    it (the raw LK's error here is larger)."""
    a, b = _shifted_pair()
    darker = (b.astype(np.float32) * 0.6 + 10).astype(np.uint8)
    patches, ep, dst, init = _edges()
    errs = {}
    for normalise in (False, True):
        fe = LucasKanadeTargets(_Offset((1.5, -1.0)), normalise=normalise)
        fe.add_frame(0, a)
        fe.add_frame(1, darker)
        es = fe.predict(patches, ep, dst, init)
        errs[normalise] = float((es.target_uv - init).norm(dim=-1).median())
    assert fe.name == "stub+lkn"
    assert errs[True] < 0.15 and errs[True] < errs[False]


def test_the_refined_front_end_gives_targets_with_gradients_into_the_refiner_only() -> None:
    from avio.frontend.refined import RefinedFrontend
    from avio.learning.refiner import PhotometricRefiner

    ref = PhotometricRefiner(init_bias=0.0, normalise=False)
    fe = RefinedFrontend(_Offset((1.5, -1.0)), ref)
    for i, image in enumerate(_shifted_pair()):
        fe.add_frame(i, image)
    patches, ep, dst, init = _edges()
    frozen = fe.predict(patches, ep, dst, init)
    es, target, conf, anchor = fe.predict_differentiable(patches, ep, dst, init)
    assert anchor is None and not conf.requires_grad and target.requires_grad
    assert torch.allclose(es.target_uv, frozen.target_uv) and torch.equal(
        es.target_uv, target.detach().to(es.target_uv.dtype))
    err = (target.detach() - init).norm(dim=-1)  # alpha 0.5, zero feature weights: half-way
    assert float(err.median()) == pytest.approx(0.5 * np.hypot(1.5, 1.0), abs=0.1)
    ((target - init) ** 2).sum().backward()
    assert ref.bias.grad is not None and float(ref.bias.grad) < 0  # opening it helps
    assert 0.3 < fe.alpha_mean[-1] <= 0.5
    # the same edges again: every LK refinement comes from the cache, the targets unchanged
    edges_before, reused_before = fe.edges, fe.reused
    again = fe.predict(patches, ep, dst, init)
    assert fe.reused - reused_before == fe.edges - edges_before == len(init)
    assert torch.equal(again.target_uv, frozen.target_uv)
    fe.remove_frame(0)  # the cache forgets the frame's edges with it
    assert not fe._cache and list(fe.images) == [1]
