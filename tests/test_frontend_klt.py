"""KLT baseline: recovers ground-truth matches from perturbed starts, rejects impossible tracks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers.plane import write_plane_sequence

from avio.frontend.edges import PatchSet
from avio.frontend.klt import MIN_CONF, KltFrontend
from avio.geometry.projection import reproject
from avio.learning.flow_data import ClipDataset, find_sequences


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    root = tmp_path_factory.mktemp("klt")
    write_plane_sequence(root / "s", n_frames=6, seed=4, width=192, height=128)
    return ClipDataset(find_sequences(root), 3, 1, augment=False, max_stride=1)[0]


def _edges(clip, klt: KltFrontend):  # noqa: ANN001, ANN202
    for f in range(3):
        klt.add_frame(f, clip.images[f].numpy())
    uv = klt.select_patches(0, 30)
    assert uv.shape == (30, 2)
    inv_d = 1.0 / clip.depth[0, uv[:, 1].round().long(), uv[:, 0].round().long()]
    patches = PatchSet(torch.zeros(30, dtype=torch.long), uv, inv_d)
    ep = torch.arange(30).repeat(2)
    ed = torch.tensor([1] * 30 + [2] * 30)
    gt, _ = reproject(clip.R_wb, clip.t_wb, clip.T_bc, clip.intrinsics, uv[ep], inv_d[ep],
                      torch.zeros(60, dtype=torch.long), ed)
    return patches, ep, ed, gt


def test_klt_refines_perturbed_starts(clip) -> None:  # noqa: ANN001
    klt = KltFrontend()
    patches, ep, ed, gt = _edges(clip, klt)
    init = gt + torch.randn(60, 2, generator=torch.Generator().manual_seed(0)) * 3.0
    edges = klt.predict(patches, ep, ed, init)
    h, w = clip.images.shape[1:]
    inside = (gt[:, 0] > 12) & (gt[:, 0] < w - 12) & (gt[:, 1] > 12) & (gt[:, 1] < h - 12)
    err0 = (init - gt).norm(dim=-1)[inside]
    err1 = (edges.target_uv - gt).norm(dim=-1)[inside]
    assert float(err1.median()) < 0.5 < float(err0.median())
    good = edges.confidence.mean(-1)[inside] > 0.1
    assert float(good.float().mean()) > 0.7
    assert float(err1[good].max()) < 1.5


def test_klt_flags_tracks_into_an_unrelated_image(clip) -> None:  # noqa: ANN001
    klt = KltFrontend()
    patches, ep, ed, gt = _edges(clip, klt)
    noise = np.random.default_rng(0).integers(0, 255, clip.images[1].shape, dtype=np.uint8)
    klt.add_frame(1, noise)
    edges = klt.predict(patches, ep, ed, gt)
    to_noise = ed == 1
    assert float((edges.confidence[to_noise].mean(-1) <= 0.1).float().mean()) > 0.8
    failed = edges.confidence[:, 0] == MIN_CONF
    torch.testing.assert_close(edges.target_uv[failed], gt[failed])  # failed keep their start
    klt.remove_frame(2)
    with pytest.raises(KeyError):
        klt.predict(patches, ep, ed, gt)


def test_klt_reuses_a_cached_match_only_from_nearby_starts(clip, monkeypatch) -> None:  # noqa: ANN001
    klt = KltFrontend()
    patches, ep, ed, gt = _edges(clip, klt)
    init = gt + torch.randn(60, 2, generator=torch.Generator().manual_seed(1)) * 3.0
    first = klt.predict(patches, ep, ed, init)
    tracked: list[int] = []
    track = klt._track
    monkeypatch.setattr(klt, "_track", lambda *a: tracked.append(len(a[2])) or track(*a))
    # starting where the first call ended: every good edge is served from the cache, the
    # failed ones (kept at their start, far from LK's answer) are tried again
    again = klt.predict(patches, ep, ed, first.target_uv)
    assert sum(tracked) == int((first.confidence[:, 0] == MIN_CONF).sum()) < 10
    tracked.clear()
    torch.testing.assert_close(again.target_uv, first.target_uv)
    torch.testing.assert_close(again.confidence, first.confidence)
    # the same answer as a tracker without cache started at the same points
    plain = KltFrontend(reuse_px=0.0)
    _edges(clip, plain)
    ref = plain.predict(patches, ep, ed, init)
    torch.testing.assert_close(first.target_uv, ref.target_uv)
    # far starts are tracked afresh; a replaced frame drops its cached matches
    far = klt.predict(patches, ep, ed, first.target_uv + 5.0)
    assert sum(tracked) == 60
    tracked.clear()
    klt.add_frame(2, clip.images[2].numpy())
    klt.predict(patches, ep, ed, far.target_uv)
    failed_into_1 = int(((far.confidence[:, 0] == MIN_CONF) & (ed == 1)).sum())
    assert sum(tracked) == 30 + failed_into_1
