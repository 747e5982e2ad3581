"""Online learning: the feedback losses prefer the true states, gradients reach the predictor
and the bias GRU but not the frozen encoder, the safety rules skip and roll back, learning
starts and stops mid-sequence while tracking goes on, and a killed run resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import REPO
from helpers.plane import K_TEST, PLANE_Z, write_plane_sequence
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from avio.data import open_sequence
from avio.data.synthetic import generate_sequence
from avio.data.types import ImuNoise
from avio.errors import ConfigError
from avio.eval.adaptation import (
    KILL_AT_ENV,
    AdaptConfig,
    _write_ablation,
    ablation,
    ablation_rows,
    kill_point,
    load_predictors,
    summarize_ablation,
)
from avio.eval.synthetic_windows import SmoothTrajectory
from avio.frontend.edges import PatchSet
from avio.frontend.learned import LearnedFrontend
from avio.frontend.replay_samples import refiner_samples
from avio.geometry import se3
from avio.geometry.projection import reproject
from avio.learning.bias_net import BiasNet
from avio.learning.checkpoint import default_weights_path, load_checkpoint, load_frontend
from avio.learning.online import LearningConfig, OnlineLearner, calibration_loss
from avio.learning.photometric import (
    grey_image,
    match_photometric_loss,
    photometric_loss,
    sample_bilinear,
)
from avio.learning.refiner import PhotometricRefiner
from avio.learning.replay import (
    BiasSamples,
    RefinerSamples,
    ReplayBuffer,
    bias_samples,
)
from avio.vio.adaptive import track_once
from avio.vio.run import imu_params_of
from avio.vio.visual_inertial import VioConfig, VisualInertialOdometry


# ------------------------------------------------------------------ photometric loss
@pytest.fixture(scope="module")
def plane(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_plane_sequence(tmp_path_factory.mktemp("plane") / "seq", n_frames=3, seed=3)


def _plane_problem(root: Path) -> dict:
    """Frames 0 and 1 of the plane sequence with true poses and inverse depths of a grid of
    patches in frame 0, edges to frame 1."""
    mav0 = root / "mav0"
    names = [ln.split(",") for ln in (mav0 / "cam0" / "data.csv").read_text().splitlines()[1:3]]
    images = torch.stack([grey_image(cv2.imread(str(mav0 / "cam0" / "data" / n.strip()),
                                                cv2.IMREAD_GRAYSCALE)) for _, n in names])
    gt = np.loadtxt(mav0 / "state_groundtruth_estimate0" / "data.csv", delimiter=",")
    rows = [int(np.flatnonzero(gt[:, 0].astype(np.int64) == int(t))[0]) for t, _ in names]
    p = gt[rows, 1:4]
    R = Rotation.from_quat(gt[rows][:, [5, 6, 7, 4]]).as_matrix()  # file: w x y z
    T_bc = np.eye(4)
    T_bc[:3, 3] = [0.02, -0.01, 0.0]  # as the helper writes it
    fx, fy, cx, cy = K_TEST
    uu, vv = np.meshgrid(np.linspace(25, 135, 8), np.linspace(20, 76, 5))
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    R_wc, t_wc = R[0] @ T_bc[:3, :3], R[0] @ T_bc[:3, 3] + p[0]
    rays = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], -1)
    lam = (PLANE_Z - t_wc[2]) / (rays @ R_wc.T)[:, 2]  # depth along the camera z (ray z = 1)
    P = len(uv)
    return {"images": images, "R": torch.as_tensor(R), "t": torch.as_tensor(p),
            "d": torch.as_tensor(1.0 / lam), "uv": torch.as_tensor(uv),
            "pf": torch.zeros(P, dtype=torch.long), "ep": torch.arange(P),
            "ed": torch.ones(P, dtype=torch.long), "K": torch.as_tensor(K_TEST),
            "T_bc": torch.as_tensor(T_bc)}


def _loss(pr: dict, R: torch.Tensor | None = None, t: torch.Tensor | None = None,
          d: torch.Tensor | None = None) -> float:
    loss, n = photometric_loss(pr["images"], pr["R"] if R is None else R,
                               pr["t"] if t is None else t, pr["d"] if d is None else d,
                               pr["uv"], pr["pf"], pr["ep"], pr["ed"], pr["K"], pr["T_bc"])
    assert n > 20
    return float(loss)


@settings(max_examples=15, deadline=None)
@given(axis=st.integers(0, 5), size=st.floats(0.02, 0.05), sign=st.sampled_from([-1.0, 1.0]))
def test_photometric_loss_is_lowest_at_the_true_states(plane: Path, axis: int, size: float,
                                                       sign: float) -> None:
    pr = _plane_problem(plane)
    true = _loss(pr)
    xi = torch.zeros(6, dtype=torch.float64)
    xi[axis] = sign * size  # rad or m: several pixels of image motion either way
    dR, dt = se3.expmap(xi)
    R1, t1 = se3.compose(pr["R"][1], pr["t"][1], dR, dt)
    R, t = pr["R"].clone(), pr["t"].clone()
    R[1], t[1] = R1, t1
    assert true < 0.5 * _loss(pr, R=R, t=t)
    assert true < 0.8 * _loss(pr, d=pr["d"] * (1 + 4 * sign * size))


@pytest.mark.parametrize("shift", [(1.5, 0.0), (0.0, -1.5), (1.0, 1.0)])
def test_match_loss_is_lowest_at_the_true_targets(plane: Path, shift: tuple) -> None:
    pr = _plane_problem(plane)
    true_uv, _ = reproject(pr["R"], pr["t"], pr["T_bc"], pr["K"], pr["uv"], pr["d"], pr["pf"],
                           pr["ed"])

    def loss(uv: torch.Tensor) -> float:
        value, n = match_photometric_loss(pr["images"], pr["uv"], pr["pf"], uv, pr["ed"])
        assert n > 20
        return float(value)

    assert loss(true_uv) < 0.6 * loss(true_uv + torch.tensor(shift, dtype=torch.float64))


def test_start_jitter_replay_offsets_and_gradients(plane: Path) -> None:
    """Off by default; clipped at 3 sigma and seeded; from a zero offset the jittered
    prediction is the ordinary one, and its gradient reaches the predictor, not the encoder."""
    assert OnlineLearner(None, BiasNet()).start_offsets(5) is None
    cfg = LearningConfig(start_jitter_px=4.0)
    off = OnlineLearner(None, BiasNet(), config=cfg, seed=1).start_offsets(20000)
    assert off.shape == (20000, 2) and float(off.abs().max()) <= 12.0 + 1e-12
    assert 3.8 < float(off.std()) < 4.2
    assert torch.equal(off, OnlineLearner(None, BiasNet(), config=cfg, seed=1).start_offsets(20000))
    with pytest.raises(ConfigError):
        LearningConfig(start_jitter_px=-1.0)

    pr = _plane_problem(plane)
    net = load_frontend(default_weights_path())
    fe = LearnedFrontend(net=net)
    for i in range(2):
        fe.add_frame(i, (pr["images"][i].numpy() * 255).round().astype(np.uint8))
    patches = PatchSet(pr["pf"], pr["uv"], pr["d"])
    init = pr["uv"] + torch.tensor([2.0, -1.0], dtype=torch.float64)
    _, target, _, _ = fe.predict_differentiable(patches, pr["ep"], pr["ed"], init)
    same = fe.predict_jittered(patches, pr["ep"], pr["ed"], init, torch.zeros_like(init))
    torch.testing.assert_close(same, target, rtol=0, atol=1e-4)
    moved = fe.predict_jittered(patches, pr["ep"], pr["ed"], init,
                                OnlineLearner(None, BiasNet(), config=cfg).start_offsets(len(init)))
    assert moved.requires_grad and not torch.allclose(moved, target)
    loss, n = match_photometric_loss(pr["images"], pr["uv"], pr["pf"], moved, pr["ed"])
    assert n > 0
    loss.backward()
    assert any(p.grad is not None and bool(p.grad.abs().sum() > 0)
               for p in net.update.parameters())
    assert all(p.grad is None for p in net.fnet.parameters())


def test_visual_loss_none_learns_from_the_replay_alone(plane: Path) -> None:
    """``visual_loss: none``: the predicted targets are not scored, only the start-jitter
    replay is; without a replay (or confidence target) the config is refused."""
    with pytest.raises(ConfigError, match="visual_loss none"):
        LearningConfig(visual_loss="none")
    pr = _plane_problem(plane)
    net = load_frontend(default_weights_path())
    cfg = LearningConfig(visual_loss="none", start_jitter_px=2.0, visual_every=1000)
    learner = OnlineLearner(net.update, None, config=cfg)
    learner.start(("visual",))
    for i in range(2):
        learner.add_image(i, (pr["images"][i].numpy() * 255).round().astype(np.uint8))
    true_uv, _ = reproject(pr["R"], pr["t"], pr["T_bc"], pr["K"], pr["uv"], pr["d"], pr["pf"],
                           pr["ed"])
    target = (true_uv + 0.5).requires_grad_(True)
    jittered = (true_uv + 1.0).requires_grad_(True)
    args = ([0, 1], pr["R"], pr["t"], pr["d"], pr["uv"], pr["pf"], pr["ep"], pr["ed"], pr["K"],
            pr["T_bc"], target)
    assert learner.visual_feedback(*args) is None  # no replay this frame: nothing scored
    value = learner.visual_feedback(*args, jittered)
    assert value is not None and value > 0
    assert target.grad is None and float(jittered.grad.abs().sum()) > 0


@pytest.mark.parametrize("head", ["delta", "conf"])
def test_head_learning_steps_only_its_head(plane: Path, head: str) -> None:
    """visual_params='delta_head' (match loss): only the last flow layer gets gradients and
    steps, the confidences after a step equal the pre-trained ones exactly. 'conf_head' (the
    `ba` loss, which reaches it through the solution): only the last confidence layer, the
    matches stay exactly."""
    pr = _plane_problem(plane)
    net = load_frontend(default_weights_path())
    learner = OnlineLearner(net.update, None, config=LearningConfig(
        visual_params=f"{head}_head", visual_every=1, visual_lr=1e-3 if head == "delta" else 1e-2,
        visual_loss="match" if head == "delta" else "ba"))
    layer = getattr(net.update, head)
    assert {id(p) for p in learner.visual.params} == {id(p) for p in layer.parameters()}
    fe = LearnedFrontend(net=net, edge_reuse_px=0.0)
    for i in range(2):
        img = (pr["images"][i].numpy() * 255).round().astype(np.uint8)
        fe.add_frame(i, img)
        learner.add_image(i, img)
    learner.start(("visual",))
    patches = PatchSet(pr["pf"], pr["uv"], pr["d"])
    init = pr["uv"] + torch.tensor([1.5, -1.0], dtype=torch.float64)
    before = fe.predict(patches, pr["ep"], pr["ed"], init)
    _, target, conf, no_anchor = fe.predict_differentiable(patches, pr["ep"], pr["ed"], init)
    assert no_anchor is None
    assert target.requires_grad == (head == "delta") and conf.requires_grad == (head == "conf")
    # for the ba loss, a stand-in for the solver: depths that depend on the confidences
    depth = pr["d"] if head == "delta" else pr["d"] * (1 + 0.5 * (conf.mean() - 0.5))
    w = lambda: {k: v.clone() for k, v in net.update.state_dict().items()}  # noqa: E731
    w0 = w()
    assert learner.visual_feedback([0, 1], pr["R"], pr["t"], depth, pr["uv"], pr["pf"],
                                   pr["ep"], pr["ed"], pr["K"], pr["T_bc"], target) is not None
    assert learner.stats.visual_steps == 1
    changed = {k for k, v in w().items() if not torch.equal(v, w0[k])}
    assert changed and all(k.startswith(f"{head}.") for k in changed)
    after = fe.predict(patches, pr["ep"], pr["ed"], init)
    kept, moved = ("confidence", "target_uv") if head == "delta" else ("target_uv", "confidence")
    assert torch.equal(getattr(after, kept), getattr(before, kept))
    assert not torch.equal(getattr(after, moved), getattr(before, moved))
    with pytest.raises(ConfigError, match="visual_params"):
        LearningConfig(visual_params="trunk")


def test_confidence_anchor_is_zero_at_the_start_and_pulls_the_confidences_back(
        plane: Path) -> None:
    """The anchor is a frozen copy of the predictor learning began with: zero drift before any
    step, a positive one with a gradient into the predictor after the weights moved; steps on
    the anchor term alone bring the confidences back towards the anchor's."""
    assert OnlineLearner(None, BiasNet()).anchor is None
    with pytest.raises(ConfigError, match="confidence_anchor"):
        LearningConfig(confidence_anchor=-1.0)
    pr = _plane_problem(plane)
    net = load_frontend(default_weights_path())
    learner = OnlineLearner(net.update, None, config=LearningConfig(confidence_anchor=1.0))
    assert learner.anchor is not None and learner.anchor is not net.update
    assert not any(p.requires_grad for p in learner.anchor.parameters())
    fe = LearnedFrontend(net=net, edge_reuse_px=0.0)
    for i in range(2):
        fe.add_frame(i, (pr["images"][i].numpy() * 255).round().astype(np.uint8))
    patches = PatchSet(pr["pf"], pr["uv"], pr["d"])
    init = pr["uv"] + torch.tensor([1.5, -1.0], dtype=torch.float64)

    def drift() -> torch.Tensor:
        _, _, conf, anchor_conf = fe.predict_differentiable(patches, pr["ep"], pr["ed"], init,
                                                            learner.anchor)
        return learner.confidence_drift(conf, anchor_conf)

    assert float(drift().detach()) < 1e-12
    gen = torch.Generator().manual_seed(0)  # a fixed perturbation: unseeded, some draws fail
    with torch.no_grad():
        for p in net.update.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    moved = drift()
    assert float(moved.detach()) > 1e-6 and moved.requires_grad
    opt = torch.optim.Adam(net.update.parameters(), lr=1e-3)
    for _ in range(20):
        opt.zero_grad()
        loss = drift()
        loss.backward()
        opt.step()
    assert all(p.grad is None for p in net.fnet.parameters())
    assert float(drift().detach()) < 0.5 * float(moved.detach())


def test_quantile_anchor_holds_the_distribution_not_the_edges() -> None:
    """``confidence_anchor_mode: quantile`` is zero for any reordering of the anchor's
    confidences (per axis), never above the per-edge drift, and positive once the
    distribution moves."""
    learner = OnlineLearner(None, None, config=LearningConfig(confidence_anchor_mode="quantile"))
    edge = OnlineLearner(None, None)
    gen = torch.Generator().manual_seed(0)
    anchor = torch.rand((200, 2), generator=gen, dtype=torch.float64)
    shuffled = anchor[torch.randperm(200, generator=gen)]
    assert float(learner.confidence_drift(shuffled, anchor)) == 0.0
    assert float(edge.confidence_drift(shuffled, anchor)) > 0.01
    moved = (shuffled + 0.1).requires_grad_(True)
    q = learner.confidence_drift(moved, anchor)
    value, per_edge = float(q.detach()), float(edge.confidence_drift(moved, anchor).detach())
    assert value == pytest.approx(0.01) and value <= per_edge
    q.backward()
    assert bool((moved.grad > 0).all())
    with pytest.raises(ConfigError, match="confidence_anchor_mode"):
        LearningConfig(confidence_anchor_mode="median")


def test_solver_weighted_match_loss_ignores_edges_the_solver_does_not_trust(plane: Path
                                                                           ) -> None:
    """``match_weighting: solver``: equal weights give the plain mean; an edge of weight 0
    gets no gradient, and the loss is the mean over the other edges."""
    pr = _plane_problem(plane)
    true_uv, _ = reproject(pr["R"], pr["t"], pr["T_bc"], pr["K"], pr["uv"], pr["d"], pr["pf"],
                           pr["ed"])
    uv = (true_uv + 0.7).requires_grad_(True)
    args = (pr["images"], pr["uv"], pr["pf"], uv, pr["ed"])
    plain, n = match_photometric_loss(*args)
    same, _ = match_photometric_loss(*args, weight=torch.full((len(uv),), 3.0))
    assert n > 20 and float(same.detach()) == pytest.approx(float(plain.detach()), rel=1e-12)
    w = torch.ones(len(uv), dtype=torch.float64)
    w[0] = 0.0
    loss, _ = match_photometric_loss(*args, weight=w)
    loss.backward()
    assert float(uv.grad[0].abs().sum()) == 0.0 and float(uv.grad[1:].abs().sum()) > 0
    with pytest.raises(ConfigError, match="match_weighting"):
        LearningConfig(match_weighting="confidence")


def test_anchor_reaching_the_head_alone_moves_only_the_confidence_layer(plane: Path) -> None:
    """``confidence_anchor_reach: head``: the same targets and confidences, but the
    confidences' gradient reaches the confidence layer alone (the targets' the rest)."""
    with pytest.raises(ConfigError, match="confidence_anchor_reach"):
        LearningConfig(confidence_anchor_reach="trunk")
    pr = _plane_problem(plane)
    net = load_frontend(default_weights_path())
    fe = LearnedFrontend(net=net, edge_reuse_px=0.0)
    for i in range(2):
        fe.add_frame(i, (pr["images"][i].numpy() * 255).round().astype(np.uint8))
    patches = PatchSet(pr["pf"], pr["uv"], pr["d"])
    init = pr["uv"] + torch.tensor([1.5, -1.0], dtype=torch.float64)
    _, t_all, c_all, _ = fe.predict_differentiable(patches, pr["ep"], pr["ed"], init)
    _, t_head, c_head, _ = fe.predict_differentiable(patches, pr["ep"], pr["ed"], init,
                                                     conf_head_only=True)
    assert torch.equal(t_all, t_head) and torch.equal(c_all, c_head)
    c_head.sum().backward()
    grads = {k for k, p in net.update.named_parameters()
             if p.grad is not None and bool(p.grad.abs().sum() > 0)}
    assert grads and all(k.startswith("conf.") for k in grads)


def test_confidence_target_labels_the_edges_the_solution_does_not_explain(plane: Path) -> None:
    """``confidence_target``: at the true states the labels are exp(-|residual| / px), so a
    target moved 6 px off gets a low label and the loss pushes its confidence down, while the
    matches the states explain are pushed up; off by default, its scale must be positive."""
    assert LearningConfig().confidence_target == 0.0
    with pytest.raises(ConfigError, match="confidence_target_px"):
        LearningConfig(confidence_target=1.0, confidence_target_px=0.0)
    with pytest.raises(ConfigError, match="confidence_target"):
        LearningConfig(confidence_target=-1.0)
    pr = _plane_problem(plane)
    true_uv, _ = reproject(pr["R"], pr["t"], pr["T_bc"], pr["K"], pr["uv"], pr["d"], pr["pf"],
                           pr["ed"])
    target = true_uv.clone()
    target[0] += torch.tensor([6.0, 0.0], dtype=torch.float64)
    conf = torch.full((len(target), 2), 0.5, dtype=torch.float64, requires_grad=True)
    args = (pr["R"], pr["t"], pr["d"], pr["uv"], pr["pf"], pr["ep"], pr["ed"], pr["K"],
            pr["T_bc"], 2.0)
    loss, n = calibration_loss(conf, target, *args)
    assert n == len(target)
    loss.backward()
    assert float(conf.grad[0, 0]) > 0  # label exp(-3) < 0.5: lower this confidence
    assert float(conf.grad[0, 1]) < 0 and bool((conf.grad[1:] < 0).all())  # label ~1: raise
    # the minimum is at the labels themselves
    label = torch.exp(-(target - true_uv).abs() / 2.0).clamp(1e-6, 1 - 1e-6)
    best, _ = calibration_loss(label, target, *args)
    worse, _ = calibration_loss((label + 0.1).clamp(max=1 - 1e-6), target, *args)
    assert float(best) < float(worse)
    # states are constants: no gradient flows into them
    R = pr["R"].clone().requires_grad_(True)
    loss, _ = calibration_loss(conf, target, R, *args[1:])
    loss.backward()
    assert R.grad is None and conf.grad is not None


def test_bilinear_sampling_interpolates_and_flags_outside() -> None:
    img = torch.arange(12, dtype=torch.float32).reshape(1, 3, 4)  # value = 4 v + u
    uv = torch.tensor([[1.5, 0.5], [3.0, 2.0], [-0.1, 1.0], [1.0, 2.5]], dtype=torch.float64,
                      requires_grad=True)
    val, inside = sample_bilinear(img, torch.zeros(4, dtype=torch.long), uv)
    assert inside.tolist() == [True, True, False, False]
    assert val[:2].tolist() == pytest.approx([3.5, 11.0])
    val[0].backward()
    assert uv.grad[0].tolist() == pytest.approx([1.0, 4.0])  # d/du = 1, d/dv = 4


# ------------------------------------------------------------------ IMU loss
def _imu_intervals(seed: int, n: int = 4) -> tuple:
    traj = SmoothTrajectory.random(np.random.default_rng(seed))
    noise = ImuNoise()
    t_kf = np.linspace(0.0, 0.2 * n, n + 1)
    acc, gyro, dt = [], [], []
    for a, b in zip(t_kf[:-1], t_kf[1:], strict=True):
        ts = np.arange(a, b - 1e-9, 0.005)
        acc.append(traj.specific_force(ts, noise.gravity))
        gyro.append(traj.gyro(ts))
        dt.append(np.full(len(ts), 0.005))
    R, p, v = traj.rotation(t_kf), traj.position(t_kf), traj.velocity(t_kf)
    states = (R[:-1], p[:-1], v[:-1], R[1:], p[1:], v[1:])
    return np.stack(acc), np.stack(gyro), np.stack(dt), noise, states


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_imu_loss_is_lowest_at_the_true_states(seed: int) -> None:
    acc, gyro, dt, noise, states = _imu_intervals(seed)
    learner = OnlineLearner(None, BiasNet(), noise, LearningConfig(imu_lr=1e-12))
    learner.start(("imu",))
    mask = np.ones(dt.shape, dtype=bool)
    zero = np.zeros((acc.shape[0], 3))
    true = learner.imu_feedback(acc, gyro, dt, mask, zero, zero, states)
    rng = np.random.default_rng(seed)
    for k in (1, 2, 4, 5):  # p_i, v_i, p_j, v_j
        bad = list(states)
        bad[k] = bad[k] + rng.normal(0, 0.05, bad[k].shape)
        assert true < 0.1 * learner.imu_feedback(acc, gyro, dt, mask, zero, zero, tuple(bad))
    assert true < 1e-5


# ------------------------------------------------------------------ safety
def test_non_finite_and_exploding_losses_are_skipped_then_rolled_back() -> None:
    net = BiasNet()
    cfg = LearningConfig(imu_lr=1e-2, rollback_after=3, explode_factor=5.0)
    learner = OnlineLearner(None, net, ImuNoise(), cfg)
    learner.start(("imu",))
    acc, gyro, dt, noise, states = _imu_intervals(0)
    mask = np.ones(dt.shape, dtype=bool)
    zero = np.zeros((acc.shape[0], 3))
    for _ in range(12):  # good steps build the running median and move the weights
        assert learner.imu_feedback(acc, gyro, dt, mask, zero, zero, states) is not None
    good = {k: v.clone() for k, v in net.state_dict().items()}
    assert learner.stats.imu_steps == 12
    bad_states = tuple(s * np.nan if k == 1 else s for k, s in enumerate(states))
    huge = tuple(s + 100.0 if k == 1 else s for k, s in enumerate(states))
    assert learner.imu_feedback(acc, gyro, dt, mask, zero, zero, bad_states) is None
    assert learner.imu_feedback(acc, gyro, dt, mask, zero, zero, huge) is None
    assert learner.stats.skipped == 2 and learner.stats.rollbacks == 0
    for k, v in net.state_dict().items():  # skipped steps change nothing
        assert torch.equal(v, good[k])
    assert learner.imu_feedback(acc, gyro, dt, mask, zero, zero, bad_states) is None
    assert learner.stats.rollbacks == 1
    for k, v in net.state_dict().items():
        assert torch.equal(v, good[k])
        assert torch.isfinite(v).all()


def test_unknown_modules_and_missing_networks_are_refused() -> None:
    learner = OnlineLearner(None, BiasNet())
    with pytest.raises(ConfigError, match="unknown learning modules"):
        learner.start(("depth",))
    with pytest.raises(ConfigError, match="learned front end"):
        learner.start(("visual",))
    with pytest.raises(ConfigError):
        LearningConfig(visual_every=0)
    with pytest.raises(ConfigError):
        AdaptConfig(mode="vo", modules=("imu",))


# ------------------------------------------------------------------ in the loop
@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 s of the EuRoC-like room at 376x240 (moving from the start)."""
    out = tmp_path_factory.mktemp("learn") / "room"
    generate_sequence(out, "euroc_like", 4.0, seed=5, progress=False, width=376, height=240)
    return out


def _params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@pytest.mark.slow
def test_learning_starts_and_stops_mid_sequence_and_updates_only_the_predictors(
        room: Path) -> None:
    net = load_frontend(default_weights_path())
    bias = BiasNet()
    enc0, pred0, bias0 = _params(net.fnet), _params(net.update), _params(bias)
    with open_sequence(room, stop=58) as seq:
        learner = OnlineLearner(net.update, bias, imu_params_of(seq),
                                LearningConfig(visual_every=3, visual_lr=1e-4))
        cfg = VioConfig(skip_flow_frac=0.0)  # every frame a learning iteration
        cam = seq.camera
        vio = VisualInertialOdometry(LearnedFrontend(net=net), cam.intrinsics, seq.T_bc,
                                     (cam.width, cam.height), imu_params_of(seq), cfg,
                                     bias_net=bias, learning=learner)
        assert not learner.modules  # attached, not started: tracking without learning
        for i in range(len(seq)):
            if i == 40:
                vio.learning.start(("visual", "imu"))
            if i == 52:
                vio.learning.stop()
                stopped = (_params(net.update), _params(bias))
            f = seq.frame(i)
            vio.track(i, int(f.t_ns), f.image, f.imu)
        t_ns, p, R = vio.trajectory()
    assert vio.vio_ready and len(t_ns) == 58 and np.isfinite(p).all()
    s = learner.stats
    assert s.visual_steps >= 3 and s.imu_steps >= 10 and s.rollbacks == 0
    assert all(torch.equal(v, enc0[k]) for k, v in net.fnet.state_dict().items())
    assert all(p.grad is None for p in net.fnet.parameters())
    assert any(not torch.equal(v, pred0[k]) for k, v in net.update.state_dict().items())
    assert any(not torch.equal(v, bias0[k]) for k, v in bias.state_dict().items())
    # after stop() nothing changes any more
    assert all(torch.equal(v, stopped[0][k]) for k, v in net.update.state_dict().items())
    assert all(torch.equal(v, stopped[1][k]) for k, v in bias.state_dict().items())


@pytest.mark.slow
def test_adapt_killed_mid_epoch_resumes_from_the_checkpoint(room: Path, tmp_path: Path
                                                            ) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, str(REPO / "scripts" / "adapt.py"), "--data", str(room),
           "--epochs", "2", "--max-frames", "45", "--out", str(out), "--no-progress",
           "--threads", "1"]
    # Killed by the program itself (AVIO_KILL_AT) at frame 20 of epoch 2, as kill -9 would:
    # inside that epoch on any machine, however fast.
    killed = subprocess.run(cmd, env={**os.environ, "AVIO_KILL_AT": "2:20"},
                            capture_output=True, text=True, timeout=900)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    ckpt = out / "checkpoint.pt"
    first = load_checkpoint(ckpt)
    assert first["epoch"] == 1  # the epoch in progress is lost, nothing else
    assert not [p for p in out.rglob("*.tmp")]  # no half-written file left
    # the default schedule adapts the refiner after the network (the network stays frozen);
    # its file is the checkpoint's when the gate kept epoch 1, else there is none and the
    # checkpoint's learner is rolled back to where learning began
    ref_file = out / "refiner_adapted.safetensors"
    kept = first["gate"]["kept"] is not None
    assert ref_file.is_file() == kept
    weights1 = (PhotometricRefiner.load(ref_file) if kept else PhotometricRefiner()).state_dict()
    for k, v in first["learner"]["visual"]["module"].items():
        assert torch.equal(v, weights1[k])
    net1 = load_frontend(out / "frontend_adapted.safetensors").update.state_dict()
    net0 = load_frontend(default_weights_path()).update.state_dict()
    assert all(torch.equal(v, net0[k]) for k, v in net1.items())
    header = (out / "adapt_log.csv").read_text().splitlines()[0]
    assert "gate_keep" in header and "gate_criterion_px" in header  # the gate is on
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    final = load_checkpoint(ckpt)
    assert final["epoch"] == 2  # the rows compared as JSON: a criterion may be NaN
    assert json.dumps(final["rows"][:2]) == json.dumps(first["rows"])
    log_text = (out / "adapt_log.csv").read_text().splitlines()
    assert len(log_text) == 4 and log_text[0].startswith("epoch,sequence")
    for name in ("bias_adapted.safetensors", "ate_over_epochs.png",
                 "trajectory_before_after.png"):
        assert (out / name).is_file(), name
    assert list((out / "tensorboard").iterdir())
    bad = subprocess.run([*cmd, "--resume", "--preset", "paper"], capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode == 2 and "another configuration" in bad.stderr


def test_kill_point_reads_epoch_and_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KILL_AT_ENV, raising=False)
    assert kill_point(2) is None
    monkeypatch.setenv(KILL_AT_ENV, "2:20")
    assert kill_point(1) is None and kill_point(3) is None
    hook = kill_point(2)
    assert hook is not None
    hook(19, None)  # before the frame: nothing happens
    monkeypatch.setenv(KILL_AT_ENV, "two")
    with pytest.raises(ConfigError, match="EPOCH:FRAME"):
        kill_point(2)


def test_resumed_learner_state_equals_the_checkpoint() -> None:
    net = BiasNet()
    learner = OnlineLearner(None, net, ImuNoise(), LearningConfig(imu_lr=1e-2))
    learner.start(("imu",))
    acc, gyro, dt, noise, states = _imu_intervals(1)
    mask = np.ones(dt.shape, dtype=bool)
    zero = np.zeros((acc.shape[0], 3))
    for _ in range(3):
        learner.imu_feedback(acc, gyro, dt, mask, zero, zero, states)
    saved = learner.state_dict()
    other = OnlineLearner(None, BiasNet(), ImuNoise(), LearningConfig(imu_lr=1e-2))
    other.load_state_dict(saved)
    for k, v in other.bias_net.state_dict().items():
        assert torch.equal(v, net.state_dict()[k])
    other.start(("imu",))
    a = learner.imu_feedback(acc, gyro, dt, mask, zero, zero, states)
    b = other.imu_feedback(acc, gyro, dt, mask, zero, zero, states)
    assert a == pytest.approx(b, rel=1e-6)  # optimiser moments restored too


def test_ablation_summary_medians_and_improvements() -> None:
    runs = [{"sequence": "s", "method": m, "trial": k, "mode": mode, "ate_se3_m": v,
             "ate_sim3_m": v / 2, "epipolar_median_px": 1.0, "fps": 1.0}
            for m, mode, vals in (("V_PT+I_RW", "vio", (0.1, 0.3, 0.2)),
                                  ("V_AD+I_AD", "vio", (0.1, 0.15, 0.2)),
                                  ("V_PT (VO)", "vo", (0.2, 0.2, 0.2)),
                                  ("V_AD (VO)", "vo", (0.1, 0.1, 0.1)))
            for k, v in enumerate(vals)]
    s = summarize_ablation(runs)["s"]
    assert s["V_PT+I_RW"]["median"] == pytest.approx(0.2)
    assert s["V_AD+I_AD"]["median"] == pytest.approx(0.15)
    assert s["V_AD+I_AD"]["improvement_pct"] == pytest.approx(25.0)
    assert s["V_AD (VO)"]["metric"] == "ate_sim3_m"
    assert s["V_AD (VO)"]["improvement_pct"] == pytest.approx(50.0)


def test_ablation_rows_keep_the_named_methods_in_table_order() -> None:
    rows = ablation_rows(["V_AD+I_RW", "V_PT+I_RW"])
    assert [r[0] for r in rows] == ["V_PT+I_RW", "V_AD+I_RW"]
    assert [r[1:] for r in rows] == [(False, "rw", "vio"), (True, "rw", "vio")]
    assert len(ablation_rows(None)) == 8


@pytest.mark.parametrize("methods", [["V_PT+I_RW", "V_XX"], []])
def test_ablation_refuses_unknown_methods_before_tracking(tmp_path: Path, methods: list) -> None:
    with pytest.raises(ConfigError, match="ablation methods must be some of V_PT\\+I_RW"):
        ablation([tmp_path / "nowhere"], tmp_path, AdaptConfig(), 1, methods=methods)
    assert not (tmp_path / "ablation.json").exists()


def test_ablation_files_carry_the_two_frame_check(tmp_path: Path) -> None:
    """``ablation.md`` / ``.json`` get the two-frame epipolar check of both predictors when it
    was run, and stay as they were without it."""
    runs = [{"sequence": "s", "method": "V_PT+I_RW", "trial": 0, "mode": "vio",
             "ate_se3_m": 0.1, "ate_sim3_m": 0.1, "epipolar_median_px": 1.0, "fps": 1.0}]
    gaps = lambda a, b: {"gaps": {"1": {"matches_used": 5, "median_px": a},  # noqa: E731
                                  "4": {"matches_used": 0} if b is None else
                                  {"matches_used": 5, "median_px": b}}}
    deep = gaps(0.3, 0.5)  # a sequence with depth: the full 2-D error too
    deep["gaps"]["1"]["full"] = {"matches_used": 4, "median_px": 0.45}
    deep["gaps"]["4"]["full"] = {"matches_used": 0}
    doc = _write_ablation(tmp_path, runs, {"s": {"V_PT": gaps(0.6, 2.5), "V_AD": gaps(0.8, None)},
                                           "d": {"V_PT": deep}})
    md = (tmp_path / "ablation.md").read_text()
    assert "| sequence | predictor | gap 1 | gap 4 |" in md
    assert "| s | V_PT | 0.60 | 2.50 |" in md and "| s | V_AD | 0.80 | - |" in md
    assert "| d | V_PT | 0.30 (0.45) | 0.50 |" in md
    saved = json.loads((tmp_path / "ablation.json").read_text())
    assert saved["pair_epipolar"]["s"]["V_AD"]["gaps"]["1"]["median_px"] == 0.8
    assert doc["pair_epipolar"] == saved["pair_epipolar"]
    _write_ablation(tmp_path, runs)
    assert "predictor" not in (tmp_path / "ablation.md").read_text()
    assert "pair_epipolar" not in json.loads((tmp_path / "ablation.json").read_text())


def test_a_checkpoint_that_cannot_be_written_keeps_the_old_one(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    from avio.learning import checkpoint

    path = tmp_path / "checkpoint.pt"
    checkpoint.save_checkpoint(path, {"epoch": 1})

    def disk_full(obj: object, f: str) -> None:
        Path(f).write_bytes(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint.torch, "save", disk_full)
    with pytest.raises(OSError, match="No space"):
        checkpoint.save_checkpoint(path, {"epoch": 2})
    monkeypatch.undo()
    assert checkpoint.load_checkpoint(path) == {"epoch": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]  # no temp left


# ------------------------------------------------------------------ replay of pre-training data
def _refiner_samples(n: int, lk_right: bool) -> RefinerSamples:
    """Edges whose exact target is the LK refinement (``lk_right``) or the network's own."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand((n, 2), generator=g, dtype=torch.float64) * 100
    refined = target + 1.0
    feats = torch.rand((n, 4), generator=g)
    return RefinerSamples(target, refined, feats, torch.ones(n, dtype=torch.bool),
                          refined.clone() if lk_right else target.clone())


@pytest.mark.parametrize("lk_right", [True, False])
def test_replay_reaches_the_refiner_through_the_visual_feedback(plane: Path, lk_right: bool
                                                                ) -> None:
    """The replay's ground-truth loss is part of the visual step: it alone gives the refiner
    its gradient here (the scored targets do not depend on it), opening the refiner where
    LK was right and closing it where the network was."""
    pr = _plane_problem(plane)
    true_uv, _ = reproject(pr["R"], pr["t"], pr["T_bc"], pr["K"], pr["uv"], pr["d"], pr["pf"],
                           pr["ed"])
    grads = {}
    for weight in (0.0, 1.0):
        refiner = PhotometricRefiner()
        cfg = LearningConfig(visual_params="refiner", visual_loss="match", visual_every=1000,
                             replay_weight=weight)
        learner = OnlineLearner(refiner, None, config=cfg)
        learner.replay = ReplayBuffer(_refiner_samples(64, lk_right), None, batch=32)
        learner.start(("visual",))
        for i in range(2):
            learner.add_image(i, (pr["images"][i].numpy() * 255).round().astype(np.uint8))
        target = (true_uv + 0.5).requires_grad_(True)
        assert learner.visual_feedback([0, 1], pr["R"], pr["t"], pr["d"], pr["uv"], pr["pf"],
                                       pr["ep"], pr["ed"], pr["K"], pr["T_bc"], target) > 0
        grads[weight] = refiner.bias.grad
    assert grads[0.0] is None
    # d loss / d bias < 0: a step raises alpha (opens) when LK was right, lowers it otherwise
    assert (float(grads[1.0]) < 0) == lk_right and float(grads[1.0]) != 0
    with pytest.raises(ConfigError, match="replay"):
        LearningConfig(visual_params="all", replay_weight=1.0)


def test_replay_reaches_the_bias_gru_through_the_imu_feedback() -> None:
    acc, gyro, dt, noise, states = _imu_intervals(0)
    mask = np.ones(dt.shape, dtype=bool)
    zero = np.zeros((acc.shape[0], 3))
    f = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    n = 8
    true_ba = torch.full((n, 3), 0.05)
    samples = BiasSamples(f(acc[:1].repeat(n, 0)), f(gyro[:1].repeat(n, 0)),
                          torch.ones((n, acc.shape[1]), dtype=torch.bool), torch.zeros(n, 3),
                          torch.zeros(n, 3), true_ba, torch.zeros(n, 3))
    norms = {}
    for weight in (0.0, 1.0):
        net = BiasNet()
        learner = OnlineLearner(None, net, noise, LearningConfig(imu_every=1000,
                                                                 replay_weight=weight,
                                                                 visual_params="refiner"))
        learner.replay = ReplayBuffer(None, samples, batch=4)
        learner.start(("imu",))
        learner.imu_feedback(acc, gyro, dt, mask, zero, zero, states)
        norms[weight] = sum(float(p.grad.abs().sum()) for p in net.parameters()
                            if p.grad is not None)
    # at the true states the IMU loss is ~0: the replay's true bias is what pulls the GRU
    assert norms[1.0] > 100 * max(norms[0.0], 1e-12)


@pytest.mark.slow
def test_replay_samples_of_a_rendered_sequence(room: Path) -> None:
    with open_sequence(room) as seq:
        b = bias_samples(seq)
        gt = seq.groundtruth
        assert len(b) >= len(seq) - 2 and b.mask.any(-1).all()
        np.testing.assert_allclose(b.prev_ba[0].numpy(), gt.ba[np.searchsorted(
            gt.t_ns, seq.frame_times_ns[0])], rtol=1e-6)
        pred = load_predictors(None, None)
        cfg = AdaptConfig(max_frames=30)
        r = refiner_samples(seq, lambda wrap: track_once(seq, pred, cfg, False, None,
                                                         wrap_frontend=wrap),
                            PhotometricRefiner())
    assert len(r) > 100 and bool(r.ok.all())
    err_net = (r.target - r.true).norm(dim=-1)
    assert float(err_net.max()) < 4.0 * np.sqrt(2)  # occlusions (far exact targets) left out
    assert r.feats.shape == (len(r), 4) and bool(torch.isfinite(r.refined).all())


@pytest.mark.slow
def test_adapt_with_the_smoothing_teacher_records_smooths_and_checkpoints_it(room: Path,
                                                                           tmp_path: Path
                                                                           ) -> None:
    """Epoch 0's frozen pass is smoothed into the teacher of epoch 1; the teacher is in the
    checkpoint, so a resumed run keeps it."""
    import dataclasses as dc

    from avio.learning.online import learning_preset
    from avio.learning.teacher import SmoothingTeacher
    from avio.vio.adaptive import replay

    cfg = AdaptConfig(epochs=1, max_frames=60,
                      learning=dc.replace(learning_preset("cpu"), teacher="smoother"))
    rows = replay(room, [], cfg, tmp_path, progress=False)
    first = next(r for r in rows if r["epoch"] == 0)
    assert first["teacher_keyframes"] > 5 and 0 < first["teacher_cost_ratio"] <= 1
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert isinstance(state["teacher"], SmoothingTeacher) and len(state["teacher"]) > 5
    with pytest.raises(ConfigError, match="mode vio"):
        AdaptConfig(mode="vo", modules=("visual",),
                    learning=dc.replace(learning_preset("cpu"), teacher="smoother"))
