"""The front-end evaluation's errors along the epipolar line: the start-echo slope, the signed
error, and the epipolar directions they are measured along."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.plane import write_plane_sequence

from avio.eval.frontend import EvalProtocol, epipolar_directions, evaluate, start_echo
from avio.frontend.edges import EdgeSet, PatchSet
from avio.geometry.projection import reproject
from avio.learning.edge_problem import TrainSettings, build_problem
from avio.learning.encoder import normalize_image
from avio.learning.flow_data import ClipDataset, find_sequences
from avio.learning.patchify import gradient_score


class EchoFrontend:
    """Returns every edge's start as its match: the worst case of leaning on the start."""

    name = "echo"
    confidence_power = 1.0

    def add_frame(self, frame_id: int, image: np.ndarray) -> None:
        pass

    def remove_frame(self, frame_id: int) -> None:
        pass

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor) -> EdgeSet:
        conf = torch.linspace(0.1, 0.9, len(edge_patch))[:, None].expand(-1, 2).contiguous()
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, init_uv.clone(), conf)


@pytest.fixture(scope="module")
def plane(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("epi")
    write_plane_sequence(root / "s", n_frames=6, seed=11, width=376, height=240)
    return root


def test_start_echo_is_the_slope_kept_of_the_start_error() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-4, 4, 20000)
    y = 0.3 * x + rng.normal(0, 0.05, x.size)
    assert start_echo(x, y, 0.3, 4.0) == pytest.approx(0.3, abs=0.01)
    assert start_echo(x, y, 0.0, 0.3) == pytest.approx(0.3, abs=0.05)
    assert start_echo(x, x, 0.0, 4.0) == pytest.approx(1.0)
    assert np.isnan(start_echo(x[:5], y[:5], 0.0, 4.0))  # fewer than 10 starts


def test_an_echoing_front_end_keeps_its_whole_start_error(plane: Path) -> None:
    m = evaluate(EchoFrontend(), find_sequences(plane),
                 EvalProtocol(clips_per_sequence=2, clip_len=3, patches=24, seed=5))
    assert m["epipolar_echo_0.3_4px"] == pytest.approx(1.0)
    assert m["median_epipolar_predicted_px"] == pytest.approx(m["median_epipolar_initial_px"])
    assert m["median_epipolar_initial_px"] > 0.1


def test_epipolar_directions_follow_the_true_match_as_the_depth_changes(plane: Path) -> None:
    ds = ClipDataset(find_sequences(plane), 3, 1, seed=3, max_stride=1, augment=False)
    clip = ds[0]
    gen = torch.Generator().manual_seed(4)
    pb = build_problem(clip, gradient_score(normalize_image(clip.images)), 24, TrainSettings(),
                       gen)
    keep = pb.gt_valid
    d, ok = epipolar_directions(clip, pb, keep)
    assert int(ok.sum()) > 20
    assert torch.allclose(d[ok].norm(dim=-1), torch.ones(int(ok.sum()), dtype=d.dtype))
    ep, ed = pb.edge_patch[keep], pb.edge_dst[keep]
    for factor, sign in ((1.2, 1.0), (0.8, -1.0)):  # nearer: along d; farther: against it
        uv, _ = reproject(clip.R_wb, clip.t_wb, clip.T_bc, clip.intrinsics, pb.patch_uv[ep],
                          pb.inv_depth_gt[ep] * factor, pb.patch_frame[ep], ed)
        step = (uv.double() - pb.gt_uv[keep].double())[ok]
        cos = (step * d[ok]).sum(-1) / step.norm(dim=-1).clamp_min(1e-12)
        assert float((sign * cos).min()) > 0.99
