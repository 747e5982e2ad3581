"""The smoothing teacher: a recorded pass becomes one batch window, the batch smoother solves
it, and the teacher's targets are the reprojections through the smoothed states."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avio.backend.batch_smoother import SmootherConfig, smooth_batch
from avio.backend.problem import SolveConfig
from avio.backend.window import Window
from avio.errors import ConfigError, DataError
from avio.eval.ceilings import TeacherTargets
from avio.eval.synthetic_windows import ground_truth_of, make_synthetic_window
from avio.frontend.edges import EdgeSet, PatchSet
from avio.geometry.projection import reproject
from avio.learning.online import LearningConfig, OnlineLearner
from avio.learning.teacher import SmoothingTeacher, WindowRecorder

FIRST_ID = 100  # frame ids of the recorded pass: any increasing ids, not window indices


class _Tracker:
    """What the recorder registers with: a VIO tracker's listener list and solve config."""

    def __init__(self) -> None:
        self.solved_listeners: list = []
        self.solve_cfg = SolveConfig(mode="learned")


def sub_window(w: Window, frames: list[int]) -> Window:
    """The window of consecutive keyframes ``frames`` of ``w``: their states, patches, the
    edges among them and their IMU intervals (what one round of a sliding window holds)."""
    ks = np.asarray(frames)
    local = {int(k): i for i, k in enumerate(ks)}
    keep_p = np.isin(w.patch_frame, ks)
    p_new = -np.ones(w.n_patches, dtype=np.int64)
    p_new[keep_p] = np.arange(int(keep_p.sum()))
    keep_e = keep_p[w.edge_patch] & np.isin(w.edge_dst, ks)
    ints = ks[:-1]
    return Window(
        t_ns=w.t_ns[ks], R_wb=w.R_wb[ks], t_wb=w.t_wb[ks], v_w=w.v_w[ks],
        bias_acc=w.bias_acc[ks], bias_gyro=w.bias_gyro[ks], inv_depth=w.inv_depth[keep_p],
        patch_uv=w.patch_uv[keep_p],
        patch_frame=np.array([local[int(k)] for k in w.patch_frame[keep_p]], dtype=np.int64),
        edge_patch=p_new[w.edge_patch[keep_e]],
        edge_dst=np.array([local[int(k)] for k in w.edge_dst[keep_e]], dtype=np.int64),
        target_uv=w.target_uv[keep_e], weight=w.weight[keep_e], intrinsics=w.intrinsics,
        image_size=w.image_size, T_bc=w.T_bc, imu_acc=w.imu_acc[ints],
        imu_gyro=w.imu_gyro[ints], imu_dt=w.imu_dt[ints], imu_mask=w.imu_mask[ints],
        bias_pred_acc=w.bias_pred_acc[ks], bias_pred_gyro=w.bias_pred_gyro[ks], imu=w.imu,
        zero_velocity=np.zeros(len(ks), dtype=bool))


def record(windows: list[tuple[list[int], Window]]) -> WindowRecorder:
    rec = WindowRecorder()
    rec.on_frame(0, _Tracker())
    for frames, w in windows:
        rec.record([FIRST_ID + k for k in frames], w, w)
    return rec


@pytest.fixture(scope="module")
def full() -> Window:
    return make_synthetic_window(seed=3, preset="cpu", outlier_frac=0.0, pixel_noise=0.3)


def _reprojection(w: Window) -> torch.Tensor:
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
    uv, _ = reproject(t(w.R_wb), t(w.t_wb), t(w.T_bc), t(w.intrinsics),
                      t(w.patch_uv)[w.edge_patch], t(w.inv_depth)[w.edge_patch],
                      torch.as_tensor(w.patch_frame)[w.edge_patch], torch.as_tensor(w.edge_dst))
    return uv


def test_recorder_registers_once_and_rebuilds_the_pass(full: Window) -> None:
    rec = WindowRecorder()
    tracker = _Tracker()
    rec.on_frame(0, tracker)
    rec.on_frame(1, tracker)
    assert tracker.solved_listeners == [rec.record]
    rec.on_frame(2, object())  # not a VIO tracker: nothing happens
    # two overlapping rounds of a sliding window cover the whole pass
    for frames in (list(range(0, 6)), list(range(4, 10))):
        w = sub_window(full, frames)
        rec.record([FIRST_ID + k for k in frames], w, w)
    batch, ids, keys = rec.batch_window()
    assert ids == [FIRST_ID + k for k in range(10)]
    np.testing.assert_array_equal(batch.t_ns, full.t_ns)
    np.testing.assert_allclose(batch.t_wb, full.t_wb)
    np.testing.assert_allclose(batch.imu_acc[batch.imu_mask], full.imu_acc[full.imu_mask])
    # every edge of the pass whose frames shared a round, each once, sorted by patch
    shared = ((full.patch_frame[full.edge_patch] < 6) & (full.edge_dst < 6)) | \
        ((full.patch_frame[full.edge_patch] >= 4) & (full.edge_dst >= 4))
    assert batch.n_edges == int(shared.sum())
    assert (np.diff(batch.edge_patch) >= 0).all()
    np.testing.assert_allclose(np.sort(_reprojection(batch).numpy().ravel()),
                               np.sort(_reprojection(full).numpy()[shared].ravel()))
    assert len(keys) == batch.n_patches


def test_a_later_round_replaces_an_edge(full: Window) -> None:
    first = sub_window(full, list(range(10)))
    later = sub_window(full, list(range(5, 10)))
    later.target_uv = later.target_uv + 2.0
    rec = record([(list(range(10)), first), (list(range(5, 10)), later)])
    batch, _, _ = rec.batch_window()
    assert batch.n_edges == full.n_edges
    # the edges of patches in frames >= 5 into frames >= 5 carry the later targets
    src_late = batch.patch_frame[batch.edge_patch] >= 5
    late = src_late & (batch.edge_dst >= 5)
    ref = {(tuple(np.rint(full.patch_uv[p] * 1000)), int(j)): full.target_uv[e]
           for e, (p, j) in enumerate(zip(full.edge_patch, full.edge_dst, strict=True))}
    for e in np.nonzero(late)[0][:50]:
        key = (tuple(np.rint(batch.patch_uv[batch.edge_patch[e]] * 1000)), int(batch.edge_dst[e]))
        np.testing.assert_allclose(batch.target_uv[e], ref[key] + 2.0)


def test_chain_keeps_the_longest_connected_run(full: Window) -> None:
    rec = record([(list(range(0, 4)), sub_window(full, list(range(0, 4)))),
                  (list(range(5, 10)), sub_window(full, list(range(5, 10))))])
    # no interval joins frames 3 and 5 (frame 4 never solved): two runs, the longer wins
    assert rec.chain() == [FIRST_ID + k for k in range(5, 10)]
    with pytest.raises(DataError, match="nothing to smooth"):
        WindowRecorder().batch_window()


def test_smoother_moves_the_pass_towards_the_truth(full: Window) -> None:
    res = smooth_batch(full, SolveConfig(mode="learned"), SmootherConfig(iters=20))
    assert res.accepted >= 1 and res.cost_after < 0.2 * res.cost_before
    R_gt, t_gt = ground_truth_of(3, "cpu")
    # gauge: the first keyframe is held at its (noisy) start; compare relative positions
    rel = lambda t: t - t[:1]  # noqa: E731
    before = np.linalg.norm(rel(full.t_wb) - rel(t_gt), axis=1).mean()
    after = np.linalg.norm(rel(res.window.t_wb) - rel(t_gt), axis=1).mean()
    assert after < 0.5 * before
    with pytest.raises(ConfigError):
        SmootherConfig(iters=0)


def test_teacher_targets_are_the_reprojection_through_its_states(full: Window) -> None:
    rec = record([(list(range(10)), full)])
    teacher, res = SmoothingTeacher.from_recorder(rec, SmootherConfig(iters=10))
    sm = res.window
    ids = np.array([FIRST_ID + k for k in range(10)])
    uv, ok = teacher.targets(ids[sm.patch_frame], sm.patch_uv, np.ones(sm.n_patches),
                             sm.edge_patch, ids[sm.edge_dst])
    assert bool(ok.all())
    # recorded patches take the smoothed depths, whatever depths the caller hands in
    torch.testing.assert_close(uv, _reprojection(sm), rtol=0, atol=1e-9)
    # an edge into a frame the teacher does not have is not given
    dst = ids[sm.edge_dst].copy()
    dst[:5] = 7
    _, ok = teacher.targets(ids[sm.patch_frame], sm.patch_uv, sm.inv_depth, sm.edge_patch, dst)
    assert not bool(ok[:5].any()) and bool(ok[5:].all())


def test_teacher_fits_the_depth_of_a_patch_it_never_saw(full: Window) -> None:
    rec = record([(list(range(10)), full)])
    teacher, res = SmoothingTeacher.from_recorder(rec, SmootherConfig(iters=10))
    sm = res.window
    ids = np.array([FIRST_ID + k for k in range(10)])
    moved = sm.copy()
    moved.patch_uv = sm.patch_uv + 0.5  # other patches: no recorded depth
    observed = _reprojection(moved).numpy()  # what they see under the smoothed states
    start = sm.inv_depth * 1.3
    uv, ok = teacher.targets(ids[moved.patch_frame], moved.patch_uv, start, moved.edge_patch,
                             ids[moved.edge_dst], observed)
    err = (uv - torch.as_tensor(observed)).norm(dim=-1)[ok]
    assert float(err.median()) < 1e-3 and float(ok.double().mean()) > 0.99
    # without observations the given depths stand: the targets then differ
    uv0, _ = teacher.targets(ids[moved.patch_frame], moved.patch_uv, start, moved.edge_patch,
                             ids[moved.edge_dst])
    assert float((uv0 - torch.as_tensor(observed)).norm(dim=-1).median()) > 0.1


def test_interval_states_and_the_imu_loss_use_the_smoothed_states(full: Window) -> None:
    rec = record([(list(range(10)), full)])
    teacher, res = SmoothingTeacher.from_recorder(rec, SmootherConfig(iters=5))
    ids = [FIRST_ID + 2, FIRST_ID + 3, 55, FIRST_ID + 4]
    states, ok = teacher.interval_states(ids)
    np.testing.assert_array_equal(ok, [True, False, False])
    np.testing.assert_allclose(states[1][0], res.window.t_wb[2])
    np.testing.assert_allclose(states[4][0], res.window.t_wb[3])


def test_teacher_loss_pulls_the_matches_to_the_teacher(full: Window) -> None:
    rec = record([(list(range(10)), full)])
    teacher, res = SmoothingTeacher.from_recorder(rec, SmootherConfig(iters=5))
    sm = res.window
    learner = OnlineLearner(None, None, config=LearningConfig(teacher="smoother"))
    learner.teacher = teacher
    frame_ids = [FIRST_ID + k for k in range(10)]
    t = lambda a: torch.as_tensor(np.asarray(a))  # noqa: E731
    exact = _reprojection(sm)
    for offset, zero in ((0.0, True), (3.0, False)):
        pred = (exact + offset).clone().requires_grad_(True)
        loss, n = learner.teacher_loss(frame_ids, t(sm.inv_depth), t(sm.patch_uv),
                                       t(sm.patch_frame), t(sm.edge_patch), t(sm.edge_dst), pred)
        loss.backward()
        assert n == sm.n_edges
        if zero:
            assert float(loss.detach()) < 1e-12 and float(pred.grad.abs().max()) < 1e-9
        else:  # Huber beyond 1 px: the loss grows linearly, gradients point back
            assert float(loss.detach()) == pytest.approx(3.0 * np.sqrt(2) - 0.5, rel=1e-6)
            assert float((pred.grad * offset).sum()) > 0
    with pytest.raises(ConfigError):
        LearningConfig(teacher="oracle")


class _Fixed:
    """A front end that returns the given targets (the network's, in the ceiling)."""

    name, confidence_power = "fixed", 1.0

    def __init__(self, target: torch.Tensor) -> None:
        self.target = target

    def predict(self, patches: PatchSet, edge_patch: torch.Tensor, edge_dst: torch.Tensor,
                init_uv: torch.Tensor, **_: object) -> EdgeSet:
        return EdgeSet(patches, edge_patch, edge_dst, init_uv, self.target,
                       torch.full_like(self.target, 0.5))


def test_the_ceiling_hands_the_teachers_targets_and_the_networks_elsewhere(full: Window
                                                                          ) -> None:
    rec = record([(list(range(10)), full)])
    teacher, res = SmoothingTeacher.from_recorder(rec, SmootherConfig(iters=5))
    sm = res.window
    ids = torch.as_tensor([FIRST_ID + k for k in range(10)])
    dst = ids[sm.edge_dst].clone()
    dst[:7] = 3  # a frame the teacher does not have
    net = torch.as_tensor(sm.target_uv) + 5.0
    patches = PatchSet(ids[sm.patch_frame], torch.as_tensor(sm.patch_uv),
                       torch.as_tensor(sm.inv_depth))
    fe = TeacherTargets(_Fixed(net), teacher)
    es = fe.predict(patches, torch.as_tensor(sm.edge_patch), dst, net.clone())
    exact = _reprojection(sm)
    torch.testing.assert_close(es.target_uv[7:], exact[7:], rtol=0, atol=1e-9)
    torch.testing.assert_close(es.target_uv[:7], net[:7])
    assert fe.given == [pytest.approx(1 - 7 / sm.n_edges)]
