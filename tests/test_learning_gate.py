"""The safety gate: its held-out frames and learning switches, the far-view criterion (near zero
for the true geometry, the drift's pixels for a drifted one), and the keep-or-roll-back rule."""

from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest
import torch
from hypothesis import example, given
from hypothesis import strategies as st

from avio.errors import ConfigError
from avio.learning.gate import (
    GateConfig,
    GateDecision,
    far_view_error,
    gated_switches,
    held_out,
    learning_switches,
    local_contrast,
)
from avio.learning.online import LearningConfig, OnlineLearner
from avio.learning.refiner import PhotometricRefiner
from avio.vio.adaptive import GateState, apply_gate
from avio.vio.keyframe_map import MapPoints

K = np.array([[100.0, 0.0, 80.0], [0.0, 100.0, 48.0], [0.0, 0.0, 1.0]])
W, H, Z, SPEED = 160, 96, 2.0, 0.1  # image, plane depth (m), camera speed along x (m/s)


def _texture() -> np.ndarray:
    rng = np.random.default_rng(0)
    t = cv2.resize(rng.random((20, 30)).astype(np.float32), (W + 80, H),
                   interpolation=cv2.INTER_CUBIC)
    return np.clip(cv2.GaussianBlur(t, (0, 0), 1.5) * 255, 0, 255).astype(np.uint8)


def _plane_run(n: int = 41) -> tuple:
    """A camera (body = camera) moving along x in front of a textured plane at depth Z: the
    images (each the texture shifted by the true flow), poses, and map points of frame 0."""
    tex = _texture()
    t_ns = (np.arange(n) * 50_000_000).astype(np.int64)
    x = SPEED * t_ns * 1e-9
    images = []
    for xi in x:
        m = np.float32([[1, 0, -K[0, 0] * xi / Z], [0, 1, 0]])
        images.append(cv2.warpAffine(tex, m, (W + 80, H), flags=cv2.INTER_LINEAR)[:, :W])
    p = np.stack([x, np.zeros(n), np.zeros(n)], -1)
    R = np.repeat(np.eye(3)[None], n, 0)
    uu, vv = np.meshgrid(np.linspace(30, 130, 6), np.linspace(25, 70, 4))
    uv = np.stack([uu.ravel(), vv.ravel()], -1)
    xyz = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * Z, (uv[:, 1] - K[1, 2]) / K[1, 1] * Z,
                    np.full(len(uv), Z)], -1)
    m = len(uv)
    pts = MapPoints(xyz, np.full(m, Z), uv, np.zeros(m, np.int64), np.zeros(m, np.int64),
                    np.full(m, 3, np.int64))
    return images, t_ns, p, R, pts


def test_far_view_error_is_near_zero_for_the_true_geometry_and_sees_drift() -> None:
    images, t_ns, p, R, pts = _plane_run()
    true = far_view_error(pts, t_ns, p, R, np.eye(4), K, images.__getitem__)
    assert true["points"] == 2 * len(pts) and true["mean_px"] < 0.2
    drifted = p.copy()
    drifted[1:, 0] += 0.04  # 4 cm of drift after the keyframe: 2 px at 2 m
    err = far_view_error(pts, t_ns, drifted, R, np.eye(4), K, images.__getitem__)
    assert err["mean_px"] == pytest.approx(K[0, 0] * 0.04 / Z, abs=0.3)
    # held-out mask: keyframe 0 not held out -> nothing measured
    none = far_view_error(pts, t_ns, p, R, np.eye(4), K, images.__getitem__,
                          frames=np.zeros(len(t_ns), bool))
    assert none["points"] == 0 and np.isnan(none["mean_px"])


def test_local_contrast_removes_an_exposure_change() -> None:
    img = _texture()
    darker = (img.astype(np.float32) * 0.5 + 20).astype(np.uint8)
    a, b = local_contrast(img).astype(float), local_contrast(darker).astype(float)
    inner = (slice(20, -20), slice(20, -20))
    assert np.abs(a - b)[inner].mean() < 4.0 < np.abs(img.astype(float) - darker)[inner].mean()


@example(4, 3, 2)
@given(st.integers(2, 40), st.integers(1, 39), st.integers(1, 250))
def test_learning_switches_learn_exactly_outside_the_held_out_frames(period: int, block: int,
                                                                    n: int) -> None:
    if block >= period:
        with pytest.raises(ConfigError):
            GateConfig(period=period, block=block)
        return
    mask = held_out(n, GateConfig(period=period, block=block))
    if n >= period:
        assert mask[: n - n % period].sum() == block * (n // period)
        assert not mask[: (period - block) // 2].any()  # not where the first one initialises
    else:
        assert mask.sum() == max(1, min(n - 1, round(n * block / period)))
        assert not mask[-1] or n == 1  # the far views of a short sequence's block exist
    switches = learning_switches(mask, ("visual", "imu"))
    on = False
    for i in range(n):
        if i in switches:
            on = bool(switches[i])
        assert on == (not mask[i])


@given(st.integers(1, 300), st.integers(0, 300), st.one_of(st.none(), st.integers(1, 320)))
def test_gated_switches_learn_in_the_range_outside_the_held_out_frames(n: int, start: int,
                                                                      stop: int | None) -> None:
    mask = held_out(n, GateConfig())
    switches = gated_switches(n, ("visual",), start, stop)
    on = False
    for i in range(n):
        if i in switches:
            on = bool(switches[i])
        inside = i >= start and (stop is None or i < stop)
        assert on == (inside and not mask[i])


def test_gate_decision_needs_the_margin_and_a_finite_criterion() -> None:
    assert GateDecision.of(0.97, 1.0, 0.02).keep
    assert not GateDecision.of(0.99, 1.0, 0.02).keep
    assert not GateDecision.of(float("nan"), 1.0, 0.0).keep
    assert GateDecision.of(3.0, float("nan"), 0.02).keep


def _weights(m: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in m.state_dict().items()}


def test_the_gate_rolls_back_a_step_that_makes_its_criterion_worse() -> None:
    ref = PhotometricRefiner()
    learner = OnlineLearner(ref, None, config=LearningConfig(visual_params="refiner"))
    gate = GateState(criterion=5.0, initial=copy.deepcopy(learner.state_dict()))
    start = _weights(ref)
    with torch.no_grad():
        ref.bias += 2.0  # a learning step
    worse = apply_gate(learner, gate, 6.0, 0.02)
    assert not worse.keep and gate.criterion == 5.0
    assert all(torch.equal(v, start[k]) for k, v in ref.state_dict().items())  # rolled back
    with torch.no_grad():
        ref.bias += 1.0
    moved = _weights(ref)
    better = apply_gate(learner, gate, 4.0, 0.02)
    assert better.keep and gate.criterion == 4.0
    assert all(torch.equal(v, moved[k]) for k, v in ref.state_dict().items())
    with torch.no_grad():
        ref.bias -= 5.0
    apply_gate(learner, gate, 4.5, 0.02)  # worse than the kept 4.0: back to the kept state
    assert all(torch.equal(v, moved[k]) for k, v in ref.state_dict().items())
