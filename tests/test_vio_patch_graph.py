"""Window bookkeeping: frames, patches, edge construction, keyframe motion and pose history."""

from __future__ import annotations

import math

import pytest
import torch

from avio.geometry import se3
from avio.vio.patch_graph import PatchGraph
from avio.vio.pose_history import PoseHistory

K = torch.tensor([200.0, 200.0, 160.0, 120.0], dtype=torch.float64)
SIZE = (320, 240)
T_BC = torch.eye(4, dtype=torch.float64)


def _pose(x: float) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.eye(3, dtype=torch.float64), torch.tensor([x, 0.0, 0.0], dtype=torch.float64)


def _graph(xs: list[float], uv: torch.Tensor) -> PatchGraph:
    g = PatchGraph()
    for k, x in enumerate(xs):
        g.add_frame(10 + k, 1000 * (k + 1), *_pose(x))
        g.add_patches(10 + k, uv, torch.ones(uv.shape[0], dtype=torch.float64))
    return g


def test_edges_link_every_patch_to_every_other_frame_inside_the_image() -> None:
    uv = torch.tensor([[160.0, 120.0], [5.0, 120.0]], dtype=torch.float64)
    g = _graph([0.0, 0.1, 0.2], uv)
    e = g.edges(K, T_BC, SIZE, margin_px=0.0)
    src = g.patch_local_frame()[e.patch]
    assert bool((src != e.dst_local).all())
    # centre patches: 3 frames x 2 other frames; the border patch (u=5) leaves the image when
    # the camera moves +x by 0.1 at depth 1 (shift -20 px) but stays in when it moves -x.
    centre = (g.patch_uv[e.patch, 0] == 160.0).sum()
    assert int(centre) == 6
    border = e.patch[g.patch_uv[e.patch, 0] == 5.0]
    assert border.numel() == 3  # only edges into earlier frames (the camera moved +x)
    assert torch.equal(e.dst_id, torch.tensor(g.frame_ids)[e.dst_local])
    # the reprojection is the geometric one: shift of -200 * dx / depth pixels
    j = (g.patch_uv[e.patch, 0] == 160.0) & (src == 0) & (e.dst_local == 2)
    assert torch.allclose(e.init_uv[j], torch.tensor([[120.0, 120.0]], dtype=torch.float64))


def test_edges_respect_max_frame_gap_and_remove_frame_drops_its_patches() -> None:
    uv = torch.tensor([[160.0, 120.0]], dtype=torch.float64)
    g = _graph([0.0, 0.01, 0.02, 0.03], uv)
    e = g.edges(K, T_BC, SIZE, 0.0, max_frame_gap=1)
    src = g.patch_local_frame()[e.patch]
    assert int((src - e.dst_local).abs().max()) == 1 and len(e) == 6
    g.remove_frame(11)
    assert g.frame_ids == [10, 12, 13] and g.n_patches == 3
    assert 11 not in g.patch_frame.tolist()
    assert g.local_index(13) == 2


def test_thinned_edges_keep_the_near_frames_and_every_other_far_one() -> None:
    uv = torch.tensor([[160.0, 120.0]], dtype=torch.float64)
    g = _graph([0.001 * k for k in range(9)], uv)
    full = g.edges(K, T_BC, SIZE, 0.0)
    thin = g.edges(K, T_BC, SIZE, 0.0, thin_beyond=2)
    gaps = (g.patch_local_frame()[thin.patch] - thin.dst_local).abs()
    # gaps 1, 2 kept, then 4, 6, 8; never 3, 5, 7
    assert set(gaps.tolist()) == {1, 2, 4, 6, 8}
    kept = {(int(p), int(d)) for p, d in zip(thin.patch, thin.dst_local, strict=True)}
    every = {(int(p), int(d)) for p, d in zip(full.patch, full.dst_local, strict=True)}
    assert kept < every  # a subset, with the same start pixels for the edges it keeps
    same = [i for i, pd in enumerate(zip(full.patch.tolist(), full.dst_local.tolist(),
                                         strict=True)) if pd in kept]
    assert torch.equal(thin.init_uv, full.init_uv[same])
    # patch at position 0: gaps 1..8 -> 1, 2, 4, 6, 8 = 5 of 8 edges
    assert int((g.patch_local_frame()[thin.patch] == 0).sum()) == 5


def test_mean_flow_is_zero_without_motion_and_grows_with_baseline() -> None:
    uv = torch.tensor([[100.0, 100.0], [200.0, 150.0]], dtype=torch.float64)
    g = _graph([0.0, 0.0, 0.05], uv)
    assert g.mean_flow(0, 1, K, T_BC) == pytest.approx(0.0, abs=1e-12)
    assert g.mean_flow(0, 2, K, T_BC) == pytest.approx(10.0, abs=1e-9)


def test_frames_must_come_in_time_order() -> None:
    g = PatchGraph()
    g.add_frame(0, 100, *_pose(0.0))
    with pytest.raises(ValueError, match="not after"):
        g.add_frame(1, 100, *_pose(0.0))


def test_pose_history_relative_frames_follow_their_reference() -> None:
    h = PoseHistory()
    R0, t0 = se3.expmap(torch.tensor([0.1, -0.2, 0.3, 1.0, 2.0, 3.0], dtype=torch.float64))
    R1, t1 = se3.expmap(torch.tensor([0.0, 0.3, 0.1, 0.5, 0.0, -1.0], dtype=torch.float64))
    h.set_relative(5, 50, ref_id=4, R_ref=R0, t_ref=t0, R=R1, t=t1)
    # the reference is still in the window and gets corrected by a rigid motion M
    Rm, tm = se3.expmap(torch.tensor([0.2, 0.0, -0.1, 0.0, 1.0, 0.0], dtype=torch.float64))
    R0c, t0c = se3.compose(Rm, tm, R0, t0)
    t_ns, p, R = h.trajectory({4: (R0c, t0c)}, {4: 40})
    assert t_ns.tolist() == [40, 50]
    R1c, t1c = se3.compose(Rm, tm, R1, t1)
    assert torch.allclose(torch.from_numpy(p[1]), t1c, atol=1e-12)
    assert torch.allclose(torch.from_numpy(R[1]), R1c, atol=1e-12)
    # once the reference retires with an absolute pose, the chain resolves through it
    h.set_absolute(4, 40, R0c, t0c)
    _, p2, _ = h.trajectory({}, {})
    assert p2[1] == pytest.approx(p[1].tolist(), abs=1e-12)
    assert not math.isnan(float(p2.sum()))
