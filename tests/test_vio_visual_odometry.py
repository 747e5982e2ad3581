"""The visual odometry loop end to end on a rendered sequence, with exact and real front ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from avio.data import open_sequence
from avio.errors import ConfigError, GroundTruthError
from avio.eval.odometry import evaluate_run, save_trajectory
from avio.eval.trajectory import read_tum
from avio.frontend.oracle import OracleFrontend
from avio.vio.run import make_frontend, run_visual_odometry
from avio.vio.visual_odometry import VisualOdometry, VoConfig


@pytest.fixture
def room(room_4s: Path) -> Path:
    """The session's 4 s EuRoC-like room (conftest)."""
    return room_4s


def test_exact_matches_give_a_near_exact_trajectory(room: Path) -> None:
    torch.manual_seed(0)
    with open_sequence(room) as seq:
        result = run_visual_odometry(seq, OracleFrontend(seq), VoConfig(), progress=False)
        ev = evaluate_run(result, seq)
    assert result["frames"] == 80 and len(result["t_ns"]) == 80
    assert np.all(np.diff(result["t_ns"]) > 0)
    sim3 = ev["ate_sim3"]
    assert sim3["n"] == 80
    # measured 5.8 mm over the 0.78 m path: frames dropped while the motion probe saw less
    # than 0.3 % of the width of flow keep the pose of their predecessor
    assert sim3["rmse"] < 0.012, sim3
    # monocular: the scale is arbitrary (normalised at initialisation), so SE(3) is far worse
    assert ev["ate_se3"]["rmse"] > 5 * sim3["rmse"]


def test_keyframes_are_dropped_but_every_frame_gets_a_pose(room: Path) -> None:
    with open_sequence(room) as seq:
        cfg = VoConfig(window=6, init_frames=4, keyframe_flow_frac=0.5, max_keyframe_gap=3)
        vo = VisualOdometry(OracleFrontend(seq), seq.camera.intrinsics, seq.T_bc,
                            (seq.camera.width, seq.camera.height), cfg)
        for i in range(40, 70):  # the camera moves from frame ~40 on
            vo.track(i, int(seq.frame_times_ns[i]), seq.frame(i).image)
        ids = vo.graph.frame_ids
        gaps = np.diff(ids)
        # a huge flow threshold drops every droppable frame, but never more than 3 apart
        assert len(ids) == 6 and gaps.max() <= cfg.max_keyframe_gap
        assert len(vo.history.relative) > 5
        t_ns, p, _ = vo.trajectory()
        assert len(t_ns) == 30 and np.isfinite(p).all()


def test_trajectory_file_round_trip(room: Path, tmp_path: Path) -> None:
    with open_sequence(room, stop=12) as seq:
        result = run_visual_odometry(seq, OracleFrontend(seq), VoConfig(init_frames=4),
                                     progress=False)
    out = save_trajectory(result, tmp_path / "traj.txt")
    back = read_tum(out)
    assert np.array_equal(back.t_ns, result["t_ns"])
    assert np.allclose(back.p_wb, result["p_wb"], atol=1e-9)


def test_bad_inputs_are_reported(room: Path) -> None:
    with pytest.raises(ConfigError, match="window"):
        VoConfig(window=2)
    with pytest.raises(ConfigError, match="init_frames"):
        VoConfig(init_frames=20)
    with pytest.raises(ConfigError, match="fixed_frames"):
        VoConfig(fixed_frames=8)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="confidence_power"):
            VoConfig(confidence_power=bad)
    for field in ("edge_frame_radius", "edge_thin_beyond"):
        with pytest.raises(ConfigError, match=field):
            VoConfig(**{field: 0})
    with pytest.raises(ConfigError, match="unknown front end"):
        make_frontend("sift")
    with pytest.raises(ConfigError, match="learned front end only"):
        make_frontend("klt", iterations=3)
    with pytest.raises(ConfigError, match="learned front end only"):
        make_frontend("klt", input_size=(752, 480))
    with pytest.raises(ConfigError, match="too small"):
        make_frontend("learned", input_size=(8, 8))
    with open_sequence(room) as seq:
        vo = VisualOdometry(OracleFrontend(seq), seq.camera.intrinsics, seq.T_bc, (640, 480))
        with pytest.raises(ValueError, match="differs from the calibration"):
            vo.track(0, int(seq.frame_times_ns[0]), seq.frame(0).image)


def test_oracle_needs_depth(mh01: Path) -> None:
    with open_sequence(mh01, stop=5) as seq, pytest.raises(GroundTruthError, match="depth"):
        OracleFrontend(seq)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "bound_m"), [("learned", 0.03), ("klt", 0.05)])
def test_real_front_ends_track_the_room(room: Path, name: str, bound_m: float) -> None:
    """Measured 0.012 m (learned, shipped weights, the visual-only defaults: no edge reuse;
    float32 and bfloat16 alike) and 0.023 m (KLT) Sim(3) ATE, 0.78 m path. (With the VIO
    front-end defaults, which this test used by mistake before, seed 0 gave 0.028 m.)"""
    torch.set_num_threads(1)
    with open_sequence(room) as seq:
        result = run_visual_odometry(seq, make_frontend(name), VoConfig(),
                                     progress=False)
        ev = evaluate_run(result, seq)
    assert np.isfinite(result["p_wb"]).all()
    assert ev["ate_sim3"]["rmse"] < bound_m, ev["ate_sim3"]
    assert result["timing"]["mean_edges_per_round"] > 1000


def test_robust_weights_follow_the_consensus() -> None:
    vo = VisualOdometry(make_frontend("klt"), np.array([200.0, 200.0, 160.0, 120.0]),
                        np.eye(4), (320, 240))
    flow = torch.zeros(100, 2, dtype=torch.float64)
    flow[:, 0] = 0.5
    flow[:5, 0] = 40.0  # five gross mismatches
    w = vo._robust_weight(flow)
    k = 3 * 1.4826 * 0.5  # 3 x the robust spread of the bulk (above the 1.28 px floor)
    assert torch.allclose(w[5:], torch.ones(95, dtype=torch.float64))
    assert torch.allclose(w[:5], torch.full((5,), k / 40.0, dtype=torch.float64))
    flow[:, 0] = 10.0  # large but consistent corrections (start-up) keep full weight
    flow[:5, 0] = 200.0
    w = vo._robust_weight(flow)
    assert bool((w[5:] == 1).all()) and float(w[0]) == pytest.approx(3 * 1.4826 * 10 / 200)
    flow[:] = 0.1  # all tiny: the floor (0.4 % of the width) keeps everything at weight 1
    flow[0, 0] = 2.56
    w = vo._robust_weight(flow)
    assert float(w[0]) == pytest.approx(0.004 * 320 / float(flow[0].norm())) and w[1] == 1


def test_initialisation_waits_for_motion(room: Path) -> None:
    with open_sequence(room) as seq:
        vo = VisualOdometry(OracleFrontend(seq), seq.camera.intrinsics, seq.T_bc,
                            (seq.camera.width, seq.camera.height))
        for i in range(30):  # the rendered camera stands still for the first ~2 s
            vo.track(i, int(seq.frame_times_ns[i]), seq.frame(i).image)
        assert not vo.initialized and len(vo.graph) == vo.cfg.init_frames - 1
        assert vo.graph.frame_ids == list(range(vo.cfg.init_frames - 1))
        for i in range(30, 70):
            vo.track(i, int(seq.frame_times_ns[i]), seq.frame(i).image)
        assert vo.initialized
        t_ns, p, _ = vo.trajectory()
        assert len(t_ns) == 70
        n0 = vo.cfg.init_frames - 1
        assert np.allclose(p[n0:30], p[n0 - 1], atol=1e-12)  # dropped: the kept frame's pose
        assert np.allclose(p[:n0], p[0], atol=1e-6)  # the kept static frames, solved


def test_solver_weights_use_the_front_ends_confidence_power_unless_overridden() -> None:
    K, size = np.array([200.0, 200.0, 160.0, 120.0]), (320, 240)
    for name, power in [("klt", 1.0), ("learned", 3.0)]:
        fe = make_frontend(name)
        assert VisualOdometry(fe, K, np.eye(4), size).confidence_power == power
        vo = VisualOdometry(fe, K, np.eye(4), size, VoConfig(confidence_power=0.0))
        assert vo.confidence_power == 0.0
