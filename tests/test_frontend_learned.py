"""Learned front end on a window: pixel scaling, feature cache, eval script end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.plane import write_plane_sequence

from avio.errors import ArgumentError, ConfigError
from avio.eval.frontend import EvalProtocol, evaluate
from avio.frontend.edges import PatchSet
from avio.frontend.learned import LearnedFrontend
from avio.learning.checkpoint import default_weights_path, export_weights
from avio.learning.flow_data import find_sequences
from avio.learning.frontend_net import FrameFeatures, FrontendConfig, FrontendNet

REPO = Path(__file__).resolve().parents[1]
TINY = FrontendConfig("tiny", 64, 48, 8, 16, 24, 32, 4, 100)


def test_zero_flow_net_returns_the_start_at_full_resolution() -> None:
    torch.manual_seed(0)
    fe = LearnedFrontend(net=FrontendNet(TINY), iterations=2)
    rng = np.random.default_rng(0)
    for f in (10, 11):
        fe.add_frame(f, rng.integers(0, 255, (96, 128), dtype=np.uint8))  # 2x the input size
    uv = fe.select_patches(10, 5, torch.Generator().manual_seed(1))
    assert uv.shape == (5, 2)
    assert bool((uv[:, 0] < 128).all() and (uv[:, 1] < 96).all())
    torch.testing.assert_close(uv % 8, torch.zeros_like(uv))  # feature grid = 8 full-res px
    patches = PatchSet(torch.full((5,), 10), uv, torch.full((5,), 0.3))
    init = uv + 3.5
    edges = fe.predict(patches, torch.arange(5), torch.full((5,), 11), init)
    torch.testing.assert_close(edges.target_uv, init)  # zero-initialised flow head
    assert bool(((edges.confidence > 0) & (edges.confidence < 1)).all())
    with pytest.raises(ArgumentError, match="differs"):
        fe.add_frame(12, np.zeros((48, 64), np.uint8))
    fe.remove_frame(11)
    with pytest.raises(KeyError):
        fe.predict(patches, torch.arange(5), torch.full((5,), 11), init)


def test_delta_is_scaled_to_full_resolution() -> None:
    torch.manual_seed(1)
    net = FrontendNet(TINY)
    with torch.no_grad():
        net.update.delta[1].bias.copy_(torch.tensor([1.0, -0.5]))  # constant feature-px flow
    fe = LearnedFrontend(net=net)
    img = np.random.default_rng(1).integers(0, 255, (96, 128), dtype=np.uint8)
    fe.add_frame(0, img)
    fe.add_frame(1, img)
    patches = PatchSet(torch.zeros(3, dtype=torch.long), torch.tensor([[40.0, 40.0]] * 3),
                       torch.ones(3))
    init = torch.tensor([[30.0, 20.0], [50.0, 60.0], [70.0, 30.0]])
    edges = fe.predict(patches, torch.arange(3), torch.ones(3, dtype=torch.long), init)
    torch.testing.assert_close(edges.target_uv - init, torch.tensor([[8.0, -4.0]] * 3))


@pytest.mark.slow
def test_eval_script_reports_both_frontends(tmp_path: Path) -> None:
    write_plane_sequence(tmp_path / "data" / "s", n_frames=6, seed=7, width=192, height=128)
    cfg = FrontendConfig("tiny", 192, 128, 8, 16, 24, 32, 12, 500)
    export_weights(FrontendNet(cfg), tmp_path / "w.safetensors", {"steps": 1, "total_steps": 3})
    out = tmp_path / "eval.json"
    cmd = [sys.executable, str(REPO / "scripts" / "eval_frontend.py"), "--data",
           str(tmp_path / "data"), "--json", str(out), "--frontend", "both", "--weights",
           str(tmp_path / "w.safetensors"), "--clips", "2", "--clip-len", "3", "--patches", "12"]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["weights"]["steps"] == 3  # all phases of a fine-tuned file, not the last one
    r = report["results"]
    for name in ("learned", "klt"):
        m = r[name]
        assert m["edges"] > 20 and 0 <= m["within_1px_ratio"] <= 1
        assert m["median_epe_initial_px"] > 0.5
    # the untrained net predicts zero flow: its error is the initial error
    assert r["learned"]["median_epe_predicted_px"] == pytest.approx(
        r["learned"]["median_epe_initial_px"], rel=1e-5)
    assert r["klt"]["median_epe_predicted_px"] < 0.5 * r["klt"]["median_epe_initial_px"]


def test_shipped_weights_halve_the_error_on_an_unseen_scene(tmp_path: Path) -> None:
    """The shipped predictor on a textured plane (a scene type never used in training)."""
    if not default_weights_path().is_file():
        pytest.skip("shipped weights not exported yet")
    write_plane_sequence(tmp_path / "s", n_frames=6, seed=11, width=376, height=240)
    m = evaluate(LearnedFrontend(), find_sequences(tmp_path),
                 EvalProtocol(clips_per_sequence=2, clip_len=3, patches=24, seed=5))
    assert m["edges"] > 100
    assert m["median_epe_predicted_px"] < 0.5 * m["median_epe_initial_px"]
    assert m["confidence_error_spearman"] < -0.2


@pytest.mark.parametrize(("image_hw", "max_size", "work_wh"), [
    ((96, 128), None, (64, 48)),  # larger than the weights' size: shrunk
    ((24, 32), None, (32, 24)),  # smaller: used as it is, never enlarged
    ((48, 100), None, (64, 32)),  # aspect kept (the tighter side decides), multiples of 8
    ((96, 128), (128, 96), (128, 96)),  # the caller's limit replaces the weights' size
])
def test_working_size_and_delta_scale(image_hw: tuple[int, int], max_size: tuple[int, int] | None,
                                      work_wh: tuple[int, int]) -> None:
    torch.manual_seed(2)
    net = FrontendNet(TINY)
    with torch.no_grad():
        net.update.delta[1].bias.copy_(torch.tensor([1.0, -0.5]))  # constant feature-px flow
    fe = LearnedFrontend(net=net, max_input_size=max_size)
    img = np.random.default_rng(2).integers(0, 255, image_hw, dtype=np.uint8)
    fe.add_frame(0, img)
    fe.add_frame(1, img)
    assert fe.input_size == work_wh
    h, w = image_hw
    patches = PatchSet(torch.zeros(1, dtype=torch.long), torch.tensor([[w / 2, h / 2]]),
                       torch.ones(1))
    init = torch.tensor([[w / 3, h / 3]])
    edges = fe.predict(patches, torch.arange(1), torch.ones(1, dtype=torch.long), init)
    per_feature_px = torch.tensor([w / work_wh[0], h / work_wh[1]]) * 4  # STRIDE 4
    torch.testing.assert_close(edges.target_uv - init, torch.tensor([[1.0, -0.5]]) * per_feature_px)


def test_new_image_size_once_all_frames_left() -> None:
    fe = LearnedFrontend(net=FrontendNet(TINY))
    fe.add_frame(0, np.zeros((96, 128), np.uint8))
    with pytest.raises(ArgumentError, match="differs"):
        fe.add_frame(1, np.zeros((24, 32), np.uint8))
    fe.remove_frame(0)
    fe.add_frame(1, np.zeros((24, 32), np.uint8))  # e.g. the next sequence of an evaluation
    assert (fe.image_size, fe.input_size) == ((32, 24), (32, 24))
    with pytest.raises(ConfigError, match="too small"):
        LearnedFrontend(net=FrontendNet(TINY), max_input_size=(8, 8))


def test_feature_slots_and_patch_cache_give_the_stacked_result() -> None:
    """Frames stored in reused slots (out of time order) and patch features reused from the
    previous call predict exactly what the network gives on the time-ordered stack."""
    torch.manual_seed(0)
    fe = LearnedFrontend()
    rng = np.random.default_rng(0)
    for k in range(12):
        fe.add_frame(k, (rng.random((240, 376)) * 255).astype(np.uint8))
    for k in range(3):
        fe.remove_frame(k)
    for k in range(12, 15):
        fe.add_frame(k, (rng.random((240, 376)) * 255).astype(np.uint8))
    ids = sorted(fe.store.slot)
    assert [fe.store.slot[i] for i in ids] != sorted(fe.store.slot[i] for i in ids)
    n_p = 60
    pf = torch.tensor(ids).repeat_interleave(n_p // len(ids) + 1)[:n_p]
    uv = torch.rand(n_p, 2) * torch.tensor([350.0, 220.0]) + 10
    patches = PatchSet(pf, uv.double(), torch.ones(n_p, dtype=torch.float64))
    ep, ed = torch.arange(n_p).repeat_interleave(len(ids)), torch.tensor(ids).repeat(n_p)
    keep = pf[ep] != ed
    ep, ed = ep[keep], ed[keep]
    init = (uv[ep] + torch.randn(len(ep), 2)).double()
    first = fe.predict(patches, ep, ed, init, iterations=2)
    again = fe.predict(patches, ep, ed, init, iterations=2)  # patch features from the cache
    local = {f: k for k, f in enumerate(ids)}
    lp = torch.tensor([local[int(i)] for i in pf])
    ld = torch.tensor([local[int(i)] for i in ed])
    st, s = fe.store, fe._scale()
    feats = FrameFeatures([torch.stack([lv[st.slot[i]] for i in ids]) for lv in st.pyramid],
                          torch.stack([st.context[st.slot[i]] for i in ids]))
    with torch.no_grad():
        g, c = fe.net.patch_features(feats, lp, uv.float() * s)
        coords = init.float() * s
        for _ in range(2):
            delta, conf = fe.net.predict(feats, g, c, lp, ep, ld, coords)
            coords = coords + delta
    assert torch.equal(first.target_uv, (coords / s).double())
    assert torch.equal(again.target_uv, first.target_uv)
    assert torch.equal(again.confidence, first.confidence)
    for k in range(15, 40):  # more frames than slots: the store grows, old frames stay put
        fe.add_frame(k, np.zeros((240, 376), np.uint8))
    assert fe.store.capacity >= 37 and torch.equal(fe.store.pyramid[0][st.slot[3]],
                                                    feats.pyramid[0][0])


def test_onnx_encoder_gives_the_torch_features() -> None:
    """ONNX Runtime runs the same frozen encoder: features equal torch's to 1e-4 (measured
    ~2e-6), at the weights' size and at another size (the export leaves H, W free)."""
    from avio.frontend.onnx_encoder import OnnxEncoder

    fe = LearnedFrontend(encoder_runtime="torch")
    onnx = OnnxEncoder(fe.net)
    rng = np.random.default_rng(3)
    for h, w in ((240, 376), (96, 128)):
        x = torch.from_numpy((rng.random((1, h, w)) * 255).astype(np.uint8))
        with torch.no_grad():
            ref = fe.net.encode(x)
        got = onnx(x)
        assert len(got.pyramid) == len(ref.pyramid)
        for a, b in zip([*got.pyramid, got.context], [*ref.pyramid, ref.context], strict=True):
            assert a.shape == b.shape
            torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    with pytest.raises(ConfigError, match="encoder runtime"):
        LearnedFrontend(encoder_runtime="tensorrt")


def test_prepare_exports_the_encoder_before_the_first_frame() -> None:
    """``prepare`` builds the ONNX Runtime session and fixes the sizes ahead of the frames; the
    frames after it get exactly the features a front end without it gives."""
    rng = np.random.default_rng(5)
    img = (rng.random((480, 752)) * 255).astype(np.uint8)
    ready, lazy = LearnedFrontend(), LearnedFrontend()
    assert ready._onnx is None
    ready.prepare((752, 480))
    assert ready._onnx is not None and ready.input_size == (376, 240)
    assert not len(ready.store)  # the warm-up frame is not stored
    ready.add_frame(0, img)
    lazy.add_frame(0, img)
    for a, b in zip(ready.store.pyramid + [ready.store.context],
                    lazy.store.pyramid + [lazy.store.context], strict=True):
        assert torch.equal(a[ready.store.slot[0]], b[lazy.store.slot[0]])
    torch_fe = LearnedFrontend(encoder_runtime="torch")
    torch_fe.prepare((752, 480))
    assert torch_fe._onnx is None and torch_fe.input_size == (376, 240)


def test_edge_reuse_keeps_the_start_of_unmoved_edges_and_recomputes_moved_ones() -> None:
    """An edge whose start moved less than edge_reuse_px keeps its correlation: same as a
    fresh prediction from the old start. Beyond the tolerance it is predicted afresh; a new
    frame in a slot forgets every edge to or from it."""
    torch.manual_seed(1)
    fresh, reuse = LearnedFrontend(edge_reuse_px=0.0), LearnedFrontend(edge_reuse_px=2.0)
    rng = np.random.default_rng(1)
    images = [(rng.random((240, 376)) * 255).astype(np.uint8) for _ in range(4)]
    for fe in (fresh, reuse):
        for k, im in enumerate(images):
            fe.add_frame(k, im)
    n_p = 20
    pf = torch.arange(4).repeat_interleave(5)
    uv = (torch.rand(n_p, 2) * torch.tensor([300.0, 180.0]) + 30).double()
    patches = PatchSet(pf, uv, torch.ones(n_p, dtype=torch.float64))
    ep, ed = torch.arange(n_p).repeat_interleave(4), torch.arange(4).repeat(n_p)
    keep = pf[ep] != ed
    ep, ed = ep[keep], ed[keep]
    init = uv[ep] + torch.randn(len(ep), 2, dtype=torch.float64)
    first = reuse.predict(patches, ep, ed, init)
    torch.testing.assert_close(first.target_uv, fresh.predict(patches, ep, ed, init).target_uv)
    moved = init.clone()
    moved[: len(ep) // 2] += 0.5  # within 2 px: reused, target = old start + new delta
    moved[len(ep) // 2:] += 5.0  # beyond: predicted from the new start
    got = reuse.predict(patches, ep, ed, moved)
    mixed = torch.cat([init[: len(ep) // 2], moved[len(ep) // 2:]])
    torch.testing.assert_close(got.target_uv, fresh.predict(patches, ep, ed, mixed).target_uv)
    assert reuse.edge_cache.hits == len(ep) // 2
    for fe in (fresh, reuse):  # frame 3 replaced: its edges are new
        fe.remove_frame(3)
        fe.add_frame(3, images[0])
    again = reuse.predict(patches, ep, ed, mixed)
    torch.testing.assert_close(again.target_uv, fresh.predict(patches, ep, ed, mixed).target_uv)
    assert reuse.edge_cache.hits == len(ep) // 2 + int(((pf[ep] != 3) & (ed != 3)).sum())
