"""The torch work on every device present (``device`` fixture: cpu, and cuda where there is
one): each result is checked against an independent CPU reference (GTSAM, the ONNX encoder
with the C++ correlation, a CPU copy of the network) with a stated tolerance; the interface
tensors come back on the CPU; and ``--device cuda`` without CUDA is one error line."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import cv2
import gtsam
import numpy as np
import pytest
import torch
from helpers import REPO, load_script
from helpers.plane import write_plane_sequence

from avio.backend.problem import SolveConfig
from avio.cli import run_main
from avio.data.synthetic import generate_sequence
from avio.data.types import ImuNoise
from avio.devices import module_device, resolve_device, to_device
from avio.errors import ConfigError
from avio.eval.solver_compare import compare_window
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window
from avio.eval.trajectory import read_tum
from avio.frontend.edges import PatchSet
from avio.frontend.learned import LearnedFrontend, default_encoder_runtime
from avio.imu.params import preintegration_params
from avio.imu.preintegration import preintegrate
from avio.learning import correspondence
from avio.learning.bias_net import BiasNet
from avio.learning.checkpoint import load_checkpoint, load_frontend
from avio.learning.edge_problem import TrainSettings
from avio.learning.flow_data import ClipDataset, find_sequences
from avio.learning.frontend_net import FrontendConfig, FrontendNet
from avio.learning.online import LearningConfig, OnlineLearner
from avio.learning.pretrain import PretrainConfig, PretrainObjective, run_pretraining

TINY = FrontendConfig("tiny", 128, 64, 8, 16, 24, 32, 12, 500)
SHIFT = (3.0, 2.0)  # px, the second frame's texture moved by this


def _shifted_frames() -> tuple[np.ndarray, np.ndarray]:
    """A smooth random texture (376x240) and the same texture moved by SHIFT."""
    rng = np.random.default_rng(0)
    tex = cv2.resize(rng.random((30, 47)).astype(np.float32), (376, 240),
                     interpolation=cv2.INTER_CUBIC)
    a = np.clip(tex * 255, 0, 255).astype(np.uint8)
    b = cv2.warpAffine(a, np.float32([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]]]), (376, 240),
                       borderMode=cv2.BORDER_REFLECT)
    return a, b


def test_resolve_device_refuses_cuda_without_it(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match="unknown device 'tpu'"):
        resolve_device("tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="sees no CUDA device.*use --device cpu"):
        resolve_device("cuda")


@pytest.mark.parametrize("script", ["run_sequence", "pretrain", "adapt", "eval_odometry"])
def test_device_cuda_without_cuda_is_one_error_line(script: str, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    args = {"run_sequence": ["--out", str(tmp_path / "o")],
            "pretrain": ["--data", str(tmp_path), "--out", str(tmp_path / "o")],
            "adapt": ["--data", str(tmp_path), "--out", str(tmp_path / "o")],
            "eval_odometry": ["--data", str(tmp_path), "--out", str(tmp_path / "o")]}[script]
    main = load_script(script).main
    assert run_main(lambda: main([*args, "--device", "cuda"])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --device cuda: torch"), err
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_encoder_runtime_defaults_to_onnx_on_cpu_and_torch_elsewhere() -> None:
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert default_encoder_runtime(cpu, None) == "onnx"
    assert default_encoder_runtime(cuda, None) == default_encoder_runtime(cpu, "torch") == "torch"
    with pytest.raises(ConfigError, match="ONNX Runtime encoder runs on the CPU only"):
        default_encoder_runtime(cuda, "onnx")
    with pytest.raises(ConfigError, match="encoder runtime 'tensorrt'"):
        default_encoder_runtime(cpu, "tensorrt")


def test_correlation_falls_back_to_torch_without_the_extension(monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    """Where ``avio._cpp`` does not import (no build for this Python), ``auto`` runs the torch
    correlation and says so; the numbers are the torch backend's."""
    import avio

    probe = correspondence.cpp_available.__wrapped__  # uncached
    assert correspondence.correlation_path("cuda") == "torch"
    monkeypatch.setitem(sys.modules, "avio._cpp", None)  # import fails
    monkeypatch.delattr(avio, "_cpp", raising=False)
    assert probe() is False
    monkeypatch.setattr(correspondence, "cpp_available", probe)
    assert correspondence.correlation_path("cpu") == "torch"
    g = torch.Generator().manual_seed(0)
    pyramid = correspondence.feature_pyramid(torch.randn(2, 8, 16, 16, generator=g), 2)
    gmap = torch.randn(5, 8, 9, generator=g)
    edge_patch, edge_dst = torch.arange(5), torch.tensor([1, 1, 0, 1, 0])
    coords = torch.rand(5, 2, generator=g) * 14
    with torch.no_grad():
        auto = correspondence.correlation(gmap, pyramid, edge_patch, edge_dst, coords)
        ref = correspondence.correlation(gmap, pyramid, edge_patch, edge_dst, coords,
                                         backend="torch")
    assert torch.equal(auto, ref)


def test_to_device_moves_tensor_fields_and_keeps_the_object_when_there() -> None:
    p = PatchSet(torch.zeros(2, dtype=torch.long), torch.ones(2, 2), torch.ones(2))
    assert to_device(p, "cpu") is p
    assert module_device(None) == torch.device("cpu")
    assert module_device(BiasNet()) == torch.device("cpu")


def test_learned_frontend_on_device_matches_the_cpu_default(device: str,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """The GPU path (torch encoder, torch correlation, everything on ``device``) against the
    CPU default (ONNX Runtime encoder, C++ correlation): targets within 2e-3 px, confidences
    within 1e-4; the results come back on the CPU in the starts' dtype."""
    a, b = _shifted_frames()
    ref = LearnedFrontend(edge_reuse_px=2.0)  # the edge cache on: its device path too
    fe = LearnedFrontend(net=copy.deepcopy(ref.net), encoder_runtime="torch", edge_reuse_px=2.0,
                         device=device)
    assert fe.encoder_runtime == "torch" and ref.encoder_runtime == "onnx"
    for f in (ref, fe):
        f.add_frame(0, a)
        f.add_frame(1, b)
    assert fe.store.context.device.type == device
    uv = ref.select_patches(0, 48, torch.Generator().manual_seed(3)).double()
    dev_uv = fe.select_patches(0, 48, torch.Generator().manual_seed(3))
    assert dev_uv.device.type == "cpu" and dev_uv.shape == (48, 2)
    patches = PatchSet(torch.zeros(48, dtype=torch.long), uv, torch.full((48,), 0.5))
    edge_patch, edge_dst = torch.arange(48), torch.ones(48, dtype=torch.long)
    want = ref.predict(patches, edge_patch, edge_dst, uv)
    monkeypatch.setattr(correspondence, "cpp_available", lambda: False)  # as on a GPU host
    for iterations in (1, 1, 2):  # the edge cache's miss, its hit, the re-reading loop
        got = fe.predict(patches, edge_patch, edge_dst, uv, iterations=iterations)
        assert got.target_uv.device.type == "cpu" and got.target_uv.dtype == torch.float64
        if iterations == 1:
            torch.testing.assert_close(got.target_uv, want.target_uv, rtol=0, atol=2e-3)
            torch.testing.assert_close(got.confidence, want.confidence, rtol=0, atol=1e-4)
    assert fe.edge_cache.hits == 48  # the second call reused every edge
    flow = want.target_uv - uv
    assert float((flow - torch.tensor(SHIFT, dtype=flow.dtype)).norm(dim=-1).median()) < 1.0
    # with gradients: the targets on the CPU, the gradients in the device's predictor
    _, target, conf, _ = fe.predict_differentiable(patches, edge_patch, edge_dst, uv)
    assert target.device.type == "cpu" and target.requires_grad
    (target.sum() + conf.sum()).backward()
    grads = [p.grad for p in fe.net.update.parameters() if p.grad is not None]
    assert grads and all(g.device.type == device and bool(torch.isfinite(g).all())
                         for g in grads)


@pytest.mark.parametrize("mode", ["learned", "random_walk"])
def test_torch_window_on_device_matches_gtsam(device: str, mode: str) -> None:
    """The torch replica's two Gauss-Newton iterations on ``device`` against GTSAM's on the
    CPU: states within 1e-6 (the back ends' own agreement, tests/test_backend_gtsam_window.py),
    the backward pass through it runs there too."""
    for seed in (0, 1):
        c = compare_window(make_synthetic_window(seed, WindowPreset(5, 8, 4)),
                           SolveConfig(mode=mode), device=device)
        assert c.trans_diff_m < 1e-6 and c.rot_diff_rad < 1e-6 and c.vel_diff_mps < 1e-6
        assert c.bias_diff < 1e-6 and c.invdepth_rel_diff < 1e-6
        assert np.isfinite(c.torch_backward_ms)


def test_preintegration_on_device_matches_gtsam(device: str) -> None:
    """Preintegrated deltas and covariance (float64) on ``device`` against GTSAM's
    PreintegratedImuMeasurements: within 1e-9."""
    rng = np.random.default_rng(4)
    n = 40
    gyro = rng.normal(size=(n, 3)) * 0.8
    acc = rng.normal(size=(n, 3)) + [0, 0, 9.81]
    dt = rng.uniform(0.004, 0.006, size=n)
    ba, bg = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.02
    noise = ImuNoise()
    t = lambda x: torch.tensor(x, dtype=torch.float64, device=device)[None]  # noqa: E731
    pre = preintegrate(t(acc), t(gyro), t(dt), t(ba), t(bg), noise)
    assert pre.cov.device.type == device
    pim = gtsam.PreintegratedImuMeasurements(preintegration_params(noise),
                                             gtsam.imuBias.ConstantBias(ba, bg))
    for k in range(n):
        pim.integrateMeasurement(acc[k], gyro[k], dt[k])
    np.testing.assert_allclose(pre.vector[0].cpu().numpy(), pim.preintegrated(), atol=1e-9)
    np.testing.assert_allclose(pre.cov[0].cpu().numpy(), pim.preintMeasCov(), atol=1e-9)


def _imu_step(bias_net: BiasNet) -> tuple[float, dict]:
    """One online-learning step of ``bias_net`` on a fixed random interval batch (numpy in, as
    the tracker hands it); the loss and the weights after it, on the CPU."""
    rng = np.random.default_rng(5)
    B, N = 3, 20
    acc = rng.normal(size=(B, N, 3)) * 0.3 + [0, 0, 9.81]
    gyro = rng.normal(size=(B, N, 3)) * 0.2
    R = np.repeat(np.eye(3)[None], B, 0)
    states = (R, rng.normal(size=(B, 3)) * 0.01, rng.normal(size=(B, 3)) * 0.1, R,
              rng.normal(size=(B, 3)) * 0.01, rng.normal(size=(B, 3)) * 0.1)
    learner = OnlineLearner(None, bias_net, config=LearningConfig(imu_lr=1e-3))
    learner.start(("imu",))
    loss = learner.imu_feedback(acc, gyro, np.full((B, N), 0.005), np.ones((B, N), bool),
                                np.zeros((B, 3)), np.zeros((B, 3)), states)
    return loss, {k: v.detach().cpu() for k, v in bias_net.state_dict().items()}


def test_online_imu_step_on_device_matches_the_cpu(device: str) -> None:
    """The bias GRU learning one step on ``device`` against a CPU copy: the same loss (rel.
    1e-5) and weights (1e-6), and the step did change them."""
    torch.manual_seed(0)
    net = BiasNet()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    ref_loss, ref_w = _imu_step(copy.deepcopy(net))
    loss, w = _imu_step(net.to(device))
    assert np.isfinite(loss) and loss == pytest.approx(ref_loss, rel=1e-5)
    assert max(float((w[k] - before[k]).abs().max()) for k in w) > 1e-5  # it learned
    for k in w:
        torch.testing.assert_close(w[k], ref_w[k], rtol=0, atol=1e-6)


@pytest.fixture(scope="module")
def planes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("planes")
    write_plane_sequence(root / "a", n_frames=6, seed=1)
    return root


def test_pretraining_loss_and_gradients_on_device_match_the_cpu(device: str,
                                                                 planes: Path) -> None:
    """One pre-training objective on ``device`` against the same network on the CPU (the
    clip's problem is drawn on the host, so both see the same patches): loss within rel.
    1e-4, gradients within 1e-4 of their largest."""
    torch.manual_seed(0)
    cpu_net = FrontendNet(TINY)
    dev_net = copy.deepcopy(cpu_net).to(device)
    clip = ClipDataset(find_sequences(planes), 3, 1, crop=(128, 64), augment=False)[0]
    st = TrainSettings(n_updates=1)
    out = []
    for net in (cpu_net, dev_net):
        loss, metrics = PretrainObjective(net, st)(clip, torch.Generator().manual_seed(5))
        loss.backward()
        out.append((loss.item(), metrics, [p.grad.cpu() for p in net.parameters()
                                           if p.grad is not None]))
    (ref, ref_m, ref_g), (got, got_m, got_g) = out
    assert np.isfinite(ref) and got == pytest.approx(ref, rel=1e-4)
    assert got_m["epe_init"] == pytest.approx(ref_m["epe_init"], rel=1e-5)
    scale = max(float(g.abs().max()) for g in ref_g)
    assert len(got_g) == len(ref_g) and scale > 0
    for g, r in zip(got_g, ref_g, strict=True):
        assert float((g - r).abs().max()) <= 1e-4 * scale


def test_pretraining_on_device_writes_weights_and_checkpoint_that_load_on_cpu(
        device: str, planes: Path, tmp_path: Path) -> None:
    """Two pre-training steps on ``device``: the exported weights and the checkpoint (model
    and optimiser) read back on the CPU, equal to the trained network's tensors."""
    cfg = PretrainConfig(data=(str(planes),), out=str(tmp_path / "run"), steps=2, clip_len=3,
                         crop=(128, 64), checkpoint_every=1,
                         settings=TrainSettings(n_updates=1))
    run_pretraining(cfg, device)
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    tensors = [*state["model"].values()] + [
        v for s in state["optimizer"]["state"].values() for v in s.values()
        if isinstance(v, torch.Tensor)]
    assert tensors and all(t.device.type == "cpu" for t in tensors)
    net = load_frontend(tmp_path / "run" / "frontend_latest.safetensors")
    for k, v in net.state_dict().items():
        assert torch.equal(v, state["model"][k]), k
    # and back onto the device: the checkpoint's optimiser resumes there
    moved = FrontendNet(net.config).to(device)
    moved.load_state_dict(state["model"])
    opt = torch.optim.AdamW(moved.parameters())
    opt.load_state_dict(state["optimizer"])
    assert all(v.device.type == device for s in opt.state.values() for v in s.values()
               if isinstance(v, torch.Tensor) and v.dim() > 0)


def test_bias_net_saved_from_device_loads_on_cpu(device: str, tmp_path: Path) -> None:
    torch.manual_seed(1)
    net = BiasNet().to(device)
    net.save(tmp_path / "bias.safetensors")
    back = BiasNet.load(tmp_path / "bias.safetensors")
    assert module_device(back) == torch.device("cpu")
    for k, v in back.state_dict().items():
        assert torch.equal(v, net.state_dict()[k].cpu()), k


@pytest.fixture(scope="module")
def short_room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dev_run") / "short"
    # seed 21 stands still for ~2 s, then moves (as tests/test_scripts_run_sequence.py)
    generate_sequence(out, "euroc_like", 3.3, seed=21, progress=False, width=376, height=240)
    return out


def _track(data: Path, out: Path, *extra: str) -> tuple[dict, np.ndarray]:
    p = subprocess.run([sys.executable, "scripts/run_sequence.py", "--data", str(data),
                        "--out", str(out), "--no-progress", "--no-plot", "--threads", "1",
                        *extra], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return json.loads((out / "summary.json").read_text()), read_tum(out / "trajectory.txt").p_wb


@pytest.fixture(scope="module")
def cpu_reference(short_room: Path, tmp_path_factory: pytest.TempPathFactory
                  ) -> tuple[dict, np.ndarray]:
    """The default run (CPU, GTSAM window, ONNX encoder) of the short room."""
    return _track(short_room, tmp_path_factory.mktemp("ref") / "out")


@pytest.mark.slow
def test_run_sequence_on_device_with_torch_backend_matches_the_cpu_default(
        device: str, short_room: Path, cpu_reference: tuple[dict, np.ndarray],
        tmp_path: Path) -> None:
    """``run_sequence --device D --backend torch --encoder-runtime torch`` against the default
    CPU run: the same frames and initialisation, positions within 5 mm, ``device`` and
    ``precision`` recorded in summary.json."""
    ref, ref_p = cpu_reference
    summary, p = _track(short_room, tmp_path / "out", "--device", device, "--backend",
                        "torch", "--encoder-runtime", "torch")
    assert summary["device"] == device and ref["device"] == "cpu"
    assert summary["backend"] == "torch" and summary["encoder_runtime"] == "torch"
    assert summary["precision"] in ("fp32", "bf16")
    assert summary["init"]["kind"] == ref["init"]["kind"] == "static"
    assert p.shape == ref_p.shape
    assert float(np.abs(p - ref_p).max()) < 5e-3
