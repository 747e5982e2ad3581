"""Correspondence predictor: correlation equals brute force, neighbour lookup, no hidden state."""

from __future__ import annotations

import torch

from avio.learning.correspondence import (
    CorrespondencePredictor,
    SoftAggregate,
    correlation,
    feature_pyramid,
    neighbor_edges,
)
from avio.learning.patchify import bilinear_sample, patch_offsets


def test_correlation_matches_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    fmap = torch.randn(3, 8, 24, 32, generator=g, dtype=torch.float64)
    pyr = feature_pyramid(fmap, 2)
    gmap = torch.randn(4, 8, 9, generator=g, dtype=torch.float64)
    # inside, on the border, partly and wholly outside the map (zero padding)
    edge_patch = torch.tensor([0, 1, 2, 3, 0, 1, 2, 3])
    edge_dst = torch.tensor([1, 2, 0, 1, 2, 0, 1, 2])
    coords = torch.tensor([[10.3, 7.6], [15.0, 12.0], [5.5, 5.5], [20.2, 9.9], [12.7, 11.1],
                           [-2.3, 3.1], [31.5, 23.8], [-20.0, 40.0]], dtype=torch.float64)
    corr = correlation(gmap, pyr, edge_patch, edge_dst, coords, radius=3, patch_radius=1)
    assert corr.shape == (8, 2 * 9 * 49)
    offs, win = patch_offsets(1).double(), patch_offsets(3).double()
    for e in range(8):
        k = 0
        for level in range(2):
            for p in range(9):
                pts = coords[e] / 2**level + offs[p] + win  # (49,2)
                f = bilinear_sample(pyr[level], edge_dst[e : e + 1], pts[None])[0]  # (C,49)
                ref = (gmap[edge_patch[e], :, p : p + 1] * f).sum(0) / 8**0.5
                torch.testing.assert_close(corr[e, k : k + 49], ref)
                k += 49


def test_neighbor_edges_brute_force() -> None:
    g = torch.Generator().manual_seed(1)
    pairs = {(int(a), int(b)) for a, b in torch.randint(0, 6, (40, 2), generator=g)}
    ep = torch.tensor([a for a, _ in pairs])
    ed = torch.tensor([b for _, b in pairs])
    prev, nxt = neighbor_edges(ep, ed)
    lookup = {(a, b): i for i, (a, b) in enumerate(zip(ep.tolist(), ed.tolist(), strict=True))}
    for i, (a, b) in enumerate(zip(ep.tolist(), ed.tolist(), strict=True)):
        assert prev[i].item() == lookup.get((a, b - 1), -1)
        assert nxt[i].item() == lookup.get((a, b + 1), -1)


def test_soft_aggregate_groups_are_independent() -> None:
    torch.manual_seed(2)
    agg = SoftAggregate(6).double()
    x = torch.randn(7, 6, dtype=torch.float64)
    group = torch.tensor([3, 3, 5, 5, 5, 9, 3])
    y = agg(x, group)
    torch.testing.assert_close(y[0], y[1])  # broadcast within a group
    x2 = x.clone()
    x2[2:5] += 1.0  # change group 5 only
    y2 = agg(x2, group)
    torch.testing.assert_close(y2[[0, 1, 5, 6]], y[[0, 1, 5, 6]])
    assert not torch.allclose(y2[2], y[2])
    perm = torch.randperm(7)
    torch.testing.assert_close(agg(x[perm], group[perm]), y[perm])


def _inputs(n_edges: int = 30) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(3)
    corr = torch.randn(n_edges, 882, generator=g)
    ctx = torch.randn(n_edges, 16, generator=g)
    pick = torch.randperm(8 * 5, generator=g)[:n_edges]  # distinct (patch, target) pairs
    ep, ed = pick // 5, pick % 5
    src = ep // 4
    return corr, ctx, ep, src, ed


def test_predictor_is_stateless_and_bounded() -> None:
    torch.manual_seed(4)
    net = CorrespondencePredictor(882, 16, 32)
    torch.nn.init.normal_(net.delta[1].weight)  # make deltas non-zero
    corr, ctx, ep, src, ed = _inputs()
    d1, w1 = net(corr, ctx, ep, src, ed)
    net(corr * 3 + 1, ctx - 2, ep, src, ed)  # an unrelated call in between
    d2, w2 = net(corr, ctx, ep, src, ed)
    torch.testing.assert_close(d1, d2)
    torch.testing.assert_close(w1, w2)
    assert d1.shape == (30, 2) and w1.shape == (30, 2)
    assert bool(((w1 > 0) & (w1 < 1)).all())
    assert float(d1.detach().abs().max()) > 0


def test_predictor_starts_at_zero_flow_and_is_edge_order_equivariant() -> None:
    torch.manual_seed(5)
    net = CorrespondencePredictor(882, 16, 32).double()
    corr, ctx, ep, src, ed = (t.double() if t.is_floating_point() else t for t in _inputs())
    with torch.no_grad():
        d, w = net(corr, ctx, ep, src, ed)
    assert float(d.abs().max()) == 0.0  # zero-initialised flow head
    torch.nn.init.normal_(net.delta[1].weight)
    with torch.no_grad():
        d, w = net(corr, ctx, ep, src, ed)
        perm = torch.randperm(30)
        dp, wp = net(corr[perm], ctx[perm], ep[perm], src[perm], ed[perm])
    torch.testing.assert_close(dp, d[perm])
    torch.testing.assert_close(wp, w[perm])
