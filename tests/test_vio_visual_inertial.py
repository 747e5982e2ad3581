"""The visual-inertial loop end to end on a rendered sequence: both initialisations, metric
trajectories, standing still, the two backends in the loop, and the IMU buffer."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import EUROC_V101_STATIC, require

from avio.data import open_sequence
from avio.data.synthetic import generate_sequence
from avio.data.types import ImuSamples
from avio.errors import ConfigError, DataError, ImageError
from avio.eval.odometry import evaluate_run
from avio.frontend.oracle import OracleFrontend
from avio.imu.preintegration import merge_samples
from avio.vio.imu_buffer import ImuBuffer
from avio.vio.run import make_frontend, run_visual_inertial
from avio.vio.visual_inertial import VioConfig


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 s of the EuRoC-like room at 376x240: at rest for ~1.8 s, then moving."""
    out = tmp_path_factory.mktemp("vio") / "room"
    generate_sequence(out, "euroc_like", 6.0, seed=21, progress=False, width=376, height=240)
    return out


def _run(room: Path, start: int = 0, stop: int | None = None, **cfg: object) -> tuple[dict, dict]:
    with open_sequence(room, start=start, stop=stop) as seq:
        result = run_visual_inertial(seq, OracleFrontend(seq), VioConfig(**cfg), progress=False)
        return result, evaluate_run(result, seq)


@pytest.mark.slow
def test_static_start_initialises_statically_and_is_metric(room: Path) -> None:
    result, ev = _run(room)
    assert result["init"]["kind"] == "static"
    assert result["init"]["t_s"] == pytest.approx(1.0, abs=0.06)
    n = result["frames"]
    assert len(result["t_ns"]) == n and np.isfinite(result["p_wb"]).all()
    assert result["reinitialisations"] == []
    assert result["zero_velocity_frames"] > 5  # the rest before the motion starts
    # metric without any scale alignment; measured: see the closing note
    assert ev["ate_se3"]["rmse"] < 0.03, ev["ate_se3"]
    assert abs(ev["ate_sim3"]["scale"] - 1) < 0.05


@pytest.mark.slow
def test_static_start_frees_the_tilt_that_hides_the_horizontal_bias(room: Path) -> None:
    """At rest an accelerometer bias across gravity reads as a tilt. Held at 1e-3 rad
    (``static_tilt_sigma`` None), the first keyframe keeps that tilt and the bias hiding in it
    once the camera moves: exact matches on this room gave SE(3) 0.0078 m, scale 0.990. With
    the default 0.02 rad the window trades them: 0.0033 m, scale 0.996."""
    held, ev_held = _run(room, static_tilt_sigma=None)
    free, ev_free = _run(room)
    assert held["init"]["kind"] == free["init"]["kind"] == "static"
    assert held["init"]["tilt_sigma"] is None
    assert free["init"]["tilt_sigma"] == VioConfig().static_tilt_sigma == 0.02
    assert ev_free["ate_se3"]["rmse"] < 0.6 * ev_held["ate_se3"]["rmse"], (ev_free, ev_held)
    assert abs(ev_free["ate_sim3"]["scale"] - 1) < abs(ev_held["ate_sim3"]["scale"] - 1)


def test_tilt_sigmas_must_be_positive() -> None:
    for name in ("static_tilt_sigma", "first_tilt_sigma"):
        with pytest.raises(ConfigError, match=name):
            VioConfig(**{name: 0.0})
    assert VioConfig(static_tilt_sigma=None).static_tilt_sigma is None


@pytest.mark.slow
def test_moving_start_initialises_dynamically(room: Path) -> None:
    result, ev = _run(room, start=40)  # the camera moves from frame ~40 on
    assert result["init"]["kind"] == "dynamic"
    assert result["init"]["tilt_sigma"] is None  # the alignment's tilt: first_rot_sigma
    assert result["init_attempts"][0]["kind"] == "dynamic" or not result["init_attempts"][0]["ok"]
    # every frame before the initialisation has a pose too (the bootstrap's, made metric)
    assert len(result["t_ns"]) == result["frames"]
    assert result["reinitialisations"] == []
    assert ev["ate_se3"]["rmse"] < 0.05, ev["ate_se3"]
    assert abs(ev["ate_sim3"]["scale"] - 1) < 0.1


@pytest.mark.slow
def test_frames_before_the_window_are_smoothed_again_from_the_final_anchor(room: Path) -> None:
    """When the initialisation's anchor keyframe is marginalised, the frames before it are
    smoothed once more from its final state: only they move, and every one of them."""
    on, ev_on = _run(room, start=40)
    off, ev_off = _run(room, start=40, init_resmoothing=False)
    n = on["init"]["resmoothed_frames"]  # measured: frames 0-3, before the window's 27
    assert "resmoothed_frames" not in off["init"] and n > 0
    moved = np.linalg.norm(on["p_wb"] - off["p_wb"], axis=1) > 1e-9
    # the IMU chain up to the anchor moves, and nothing else (from the anchor on the window's
    # poses are the same solves)
    assert np.nonzero(moved)[0].tolist() == list(range(n))
    np.testing.assert_array_equal(on["R_wb"][n:], off["R_wb"][n:])
    assert ev_on["ate_se3"]["rmse"] < 1.05 * ev_off["ate_se3"]["rmse"], (ev_on, ev_off)


@pytest.mark.slow
def test_moving_start_initialises_with_the_learned_front_end(room: Path) -> None:
    """The learned bootstrap is noisier than exact matches. Aligned on every 50 ms frame
    (``init_align_spacing_s: 0``), its scale came out far too small and the 4 s from frame 40
    never initialised (patch seeds 0 and 1); on frames 0.25 s apart (the default) it
    initialises by 1.75 s (measured SE(3) 0.054 / 0.033 m, Sim(3) scale error 7.0 / 4.3 %)."""
    with open_sequence(room, start=40) as seq:
        result = run_visual_inertial(seq, make_frontend("learned"), VioConfig(), progress=False)
        ev = evaluate_run(result, seq)
    assert result["init"]["kind"] == "dynamic" and result["init"]["t_s"] <= 2.5
    assert result["reinitialisations"] == []
    assert ev["ate_se3"]["rmse"] < 0.1 and abs(ev["ate_sim3"]["scale"] - 1) < 0.15, ev


@pytest.mark.slow
def test_a_bootstrap_moving_against_the_imu_is_restarted(room: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Two alignments in a row that find the visual translation opposite to the IMU's (made
    so here) restart the visual bootstrap from the newest frame; the next one initialises, and
    the frames of the first get their poses from the IMU alone."""
    import avio.vio.visual_inertial as vi

    real, calls = vi.align_visual_inertial, []

    def flipped_twice(*args: object, **kwargs: object) -> object:
        res = real(*args, **kwargs)
        calls.append(res)
        if len(calls) <= 2:  # a mirrored bootstrap: scale -5, 3.3 standard deviations below 0
            return dataclasses.replace(res, ok=False, reason="test: wrong sign", scale=-5.0,
                                       scale_rel_std=0.3)
        return res

    monkeypatch.setattr(vi, "align_visual_inertial", flipped_twice)
    with pytest.raises(ConfigError, match="init_restart_after"):
        VioConfig(init_restart_after=-1)
    result, ev = _run(room, start=40)
    restart = result["bootstrap_restarts"]
    assert len(restart) == 1 and restart[0]["frame"] == result["init_attempts"][1]["frame"]
    init = result["init"]
    assert init["kind"] == "dynamic" and init["frame"] > restart[0]["frame"]
    # the new bootstrap waits its own init_window_s before it aligns
    assert init["t_s"] >= restart[0]["t_s"] + VioConfig().init_window_s - 0.06
    assert len(result["t_ns"]) == result["frames"] and np.isfinite(result["p_wb"]).all()
    assert result["reinitialisations"] == []
    # From the initialisation on as good as without the restart. Before it (measured 0.15 m
    # over all frames): the second bootstrap saw near-constant velocity, so its alignment's
    # scale was 16 % off and its frames keep some of that; the first bootstrap's frames follow
    # the IMU alone for 1.75 s back from them.
    assert ev["ate_se3_from_init"]["rmse"] < 0.03, ev["ate_se3_from_init"]
    assert ev["ate_se3"]["rmse"] < 0.25, ev["ate_se3"]
    # turned off, the same two answers only delay it: the third alignment initialises
    calls.clear()
    off, _ = _run(room, start=40, init_restart_after=0)
    assert off["bootstrap_restarts"] == []
    assert off["init"]["frame"] == off["init_attempts"][2]["frame"] < init["frame"]


@pytest.mark.slow
def test_standing_still_does_not_drift(room: Path) -> None:
    result, _ = _run(room, stop=34)  # at rest the whole time
    p = result["p_wb"]
    assert result["init"]["kind"] == "static"
    assert float(np.linalg.norm(p - p[0], axis=1).max()) < 0.01


@pytest.mark.slow
def test_at_rest_at_most_one_frame_is_skipped_in_a_row(room: Path) -> None:
    """Two skips in a row are the default, but not after a keyframe flagged still: there the
    zero-velocity priors of the tracked frames hold the position."""
    from avio.vio.visual_inertial import VisualInertialOdometry

    with open_sequence(room, stop=36) as seq:  # at rest the whole time
        cam = seq.camera
        vio = VisualInertialOdometry(OracleFrontend(seq), cam.intrinsics, seq.T_bc,
                                     (cam.width, cam.height), seq.imu_noise, VioConfig())
        assert vio.vcfg.max_skipped_run == 2
        for i in range(len(seq)):
            f = seq.frame(i)
            vio.track(i, int(f.t_ns), f.image, f.imu)
    assert vio.zero_velocity_frames > 3 and len(vio.skipped) > 3
    assert not bool((np.diff(vio.skipped) == 1).any())


def _track_still_flags(room: Path, stop: int, **cfg: object) -> tuple[int, int, list[bool]]:
    """Track the room's first ``stop`` frames (exact matches); the still-flag count, the
    flags taken back and the window's flags at the end, oldest first."""
    from avio.vio.visual_inertial import VisualInertialOdometry

    with open_sequence(room, stop=stop) as seq:
        cam = seq.camera
        vio = VisualInertialOdometry(OracleFrontend(seq), cam.intrinsics, seq.T_bc,
                                     (cam.width, cam.height), seq.imu_noise, VioConfig(**cfg))
        for i in range(len(seq)):
            f = seq.frame(i)
            vio.track(i, int(f.t_ns), f.image, f.imu)
        flags = [vio.states[f].still for f in vio.graph.frame_ids]
    return vio.zero_velocity_frames, vio.still_released, flags


@pytest.mark.slow
def test_a_frame_seen_moving_after_rest_takes_back_the_recent_still_flags(room: Path) -> None:
    """``still_release_s``: the stillness tests lag a gentle start, so when a frame after a
    still one is not still, the window frames of the last ``still_release_s`` lose their
    zero-velocity flags; the flags before them, and every flag with the option off, stay."""
    kept, released_off, flags_off = _track_still_flags(room, 60)  # moving from ~1.8 s
    flagged, released, flags_on = _track_still_flags(room, 60, still_release_s=0.5)
    assert released_off == 0 and released > 0 and any(flags_off)
    assert flagged + released == kept  # the same frames were flagged; only those went back
    assert sum(flags_off) - sum(flags_on) == released  # and they were window frames
    with pytest.raises(ConfigError, match="still_release_s"):
        VioConfig(still_release_s=-1.0)


@pytest.mark.slow
def test_rest_is_seen_when_the_oldest_frame_has_no_edge_into_the_newest(room: Path) -> None:
    """The still test measures the flow over the longest baseline the edges have. With the far
    edges thinned (a window of 12, ``edge_thin_beyond`` 3) the oldest frame of a full window
    has none into the newest: the flags are those of a run with every edge (measured 7 and 7;
    4 when the test looked only at the oldest frame). Edges cut to 4 frames apart still see
    rest (4; 0 before)."""
    every = dataclasses.replace(VioConfig().tracking, window=12)
    thinned, _, _ = _track_still_flags(room, 34, tracking=dataclasses.replace(
        every, edge_thin_beyond=3))  # at rest the whole time
    full, _, _ = _track_still_flags(room, 34, tracking=every)
    assert thinned == full > 3
    near, _, _ = _track_still_flags(room, 34, tracking=dataclasses.replace(
        every, edge_frame_radius=4))
    assert near > 0


@pytest.mark.slow
def test_gtsam_and_torch_backends_agree_in_the_loop(room: Path) -> None:
    runs = [_run(room, start=40, stop=95, backend=b)[0] for b in ("gtsam", "torch")]
    g, t = runs
    assert g["init"] == t["init"]
    assert np.array_equal(g["t_ns"], t["t_ns"])
    # the same window, factors and GN steps: equal up to float64 rounding carried over frames
    assert np.abs(g["p_wb"] - t["p_wb"]).max() < 1e-6
    assert np.abs(g["R_wb"] - t["R_wb"]).max() < 1e-6


@pytest.mark.slow
def test_random_walk_bias_mode_tracks(room: Path) -> None:
    result, ev = _run(room, start=40, imu_bias="random-walk")
    assert result["init"]["kind"] == "dynamic"
    assert ev["ate_se3"]["rmse"] < 0.05


@pytest.mark.slow
def test_the_marginalisation_prior_follows_the_window(room: Path) -> None:
    """Once the window is full the oldest keyframe is marginalised (visual factors included)
    into a dense prior whose frames stay valid window indices through culling and retiring."""
    from avio.vio.visual_inertial import VisualInertialOdometry

    with open_sequence(room, start=40, stop=100) as seq:
        cam = seq.camera
        vio = VisualInertialOdometry(OracleFrontend(seq), cam.intrinsics, seq.T_bc,
                                     (cam.width, cam.height), seq.imu_noise, VioConfig())
        widest = 0
        for i in range(len(seq)):
            f = seq.frame(i)
            vio.track(i, int(f.t_ns), f.image, f.imu)
            p = vio.prior
            if p is None:
                continue
            assert vio.vio_ready
            frames = np.asarray(p.frames)
            assert frames.min() == 0 and frames.max() < len(vio.graph)
            assert np.all(np.diff(frames) > 0) and np.isfinite(p.A).all()
            assert p.A.shape[1] == 15 * frames.size
            widest = max(widest, frames.size)
        # the patches of a leaving keyframe tie more than its IMU successor
        assert widest > 2


@pytest.mark.slow
def test_frames_that_barely_moved_are_skipped_and_still_get_poses(room: Path) -> None:
    """Skipping (``skip_flow_frac``) leaves frames out of tracking, never more than
    ``max_skipped_run`` in a row, and every skipped frame still gets a metric pose."""
    from avio.vio.visual_inertial import VisualInertialOdometry

    full, ev_full = _run(room, start=40, skip_flow_frac=0.0)
    skip, ev_skip = _run(room, start=40, skip_flow_frac=0.02)
    assert full["skipped_frames"] == 0
    assert 0 < skip["skipped_frames"] < skip["frames"] / 2
    assert len(skip["t_ns"]) == skip["frames"] and np.isfinite(skip["p_wb"]).all()
    assert ev_skip["ate_se3"]["rmse"] < 0.05 and ev_full["ate_se3"]["rmse"] < 0.05
    with open_sequence(room, start=40, stop=110) as seq:
        cam = seq.camera
        vio = VisualInertialOdometry(OracleFrontend(seq), cam.intrinsics, seq.T_bc,
                                     (cam.width, cam.height), seq.imu_noise,
                                     VioConfig(skip_flow_frac=0.05, max_skipped_run=2))
        for i in range(len(seq)):
            f = seq.frame(i)
            vio.track(i, int(f.t_ns), f.image, f.imu)
            assert i not in vio.skipped or i not in vio.graph.frame_ids
    runs = np.split(np.asarray(vio.skipped), np.nonzero(np.diff(vio.skipped) > 1)[0] + 1)
    assert vio.skipped and max(len(r) for r in runs) == 2


@pytest.mark.slow
def test_skipped_frames_are_never_read_and_a_broken_frame_is_left_out(room: Path) -> None:
    """The run reads only the images it tracks; an image that breaks after opening drops its
    frame and hands its IMU on, and tracking goes on metric."""

    def run(broken: int | None) -> tuple[dict, dict, list[int]]:
        with open_sequence(room, start=40, stop=110) as seq:
            reads: list[int] = []
            image = seq.raw_image  # what the runner reads (the stream undistorts)

            def read(i: int) -> np.ndarray:
                reads.append(i)
                if i == broken:
                    raise ImageError(seq.path / f"{i}.png", "corrupt PNG data")
                return image(i)

            seq.raw_image = read  # type: ignore[method-assign]
            result = run_visual_inertial(seq, OracleFrontend(seq), VioConfig(), progress=False)
            return result, evaluate_run(result, seq), reads

    clean, _, reads = run(None)
    assert clean["skipped_frames"] > 0 and len(reads) == len(set(reads))
    assert len(reads) == clean["frames"] - clean["skipped_frames"] == 70 - clean["skipped_frames"]
    after = [i for i in reads if i > clean["init"]["frame"] + 3]
    k = after[len(after) // 2]  # a frame tracked after the initialisation
    out, ev, reads = run(k)
    assert out["frames"] == 69 and len(out["t_ns"]) == 69
    assert len(reads) == 69 - out["skipped_frames"] + 1 and k in reads
    assert np.isfinite(out["p_wb"]).all() and ev["ate_se3"]["rmse"] < 0.05


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="backend"):
        VioConfig(backend="ceres")
    with pytest.raises(ConfigError, match="imu_bias"):
        VioConfig(imu_bias="constant")
    with pytest.raises(ConfigError, match="bias_input"):
        VioConfig(bias_input="median")
    with pytest.raises(ConfigError, match="window_prior"):
        VioConfig(window_prior="none")
    with pytest.raises(ConfigError, match="skip_flow_frac"):
        VioConfig(skip_flow_frac=-0.01)
    with pytest.raises(ConfigError, match="max_keyframe_gap"):
        base = VioConfig()
        VioConfig(tracking=dataclasses.replace(base.tracking, max_keyframe_gap=None))


def _samples(t0: float, t1: float, rate: float = 200.0) -> ImuSamples:
    t = np.arange(int(round(t0 * 1e9)), int(round(t1 * 1e9)) + 1, int(1e9 / rate))
    n = len(t)
    return ImuSamples(t.astype(np.int64), np.tile([0.0, 0.0, 0.1], (n, 1)),
                      np.arange(3 * n, dtype=float).reshape(n, 3))


def test_imu_buffer_merges_raw_intervals_once() -> None:
    buf = ImuBuffer()
    buf.add(0, _samples(0.0, 0.0))
    buf.add(1, _samples(0.0, 0.05))
    buf.add(2, _samples(0.05, 0.10))
    buf.add(3, _samples(0.10, 0.15))
    merged = buf.between(0, 3)
    assert merged.t_ns[0] == 0 and merged.t_ns[-1] == int(0.15e9)
    assert np.all(np.diff(merged.t_ns) > 0)  # the shared boundary samples appear once
    assert len(merged) == 31
    assert np.array_equal(buf.between(1, 3).t_ns, merged.t_ns[10:])
    buf.discard(3)  # an unreadable frame: its samples come again with the next one
    with pytest.raises(DataError, match="newest"):
        buf.discard(1)
    buf.add(4, merge_samples(_samples(0.10, 0.15), _samples(0.15, 0.20)))
    assert np.array_equal(buf.between(0, 4).t_ns[:31], merged.t_ns)
    assert buf.between(0, 4).t_ns[-1] == int(0.20e9) and 3 not in buf
    buf.prune_before(2)
    with pytest.raises(DataError):
        buf.between(0, 3)
    with pytest.raises(DataError):
        buf.add(2, _samples(0.10, 0.15))


@pytest.mark.slow
@pytest.mark.realdata
def test_real_static_excerpt_initialises_statically_and_stays_put() -> None:
    """V1_01 standing still (real images, real ADIS16448): static initialisation, zero-velocity
    priors, and the position moves less than 2 cm over the 4.7 s (measured 1.5 cm with the
    centered IMU hold and white noise x2, seeds 0-4 1.1-1.8 cm; 1.1 cm with the forward hold and
    the noise as read, 2.1 cm with the centered hold alone; at rest every other frame after
    initialisation is skipped as barely moved, 1.9 cm tracking every frame with the old IMU
    model, 2.6 cm when two skips in a row were allowed at rest too)."""
    with open_sequence(require(EUROC_V101_STATIC)) as seq:
        result = run_visual_inertial(seq, make_frontend("learned"), VioConfig(), progress=False)
    assert result["init"]["kind"] == "static"
    assert result["reinitialisations"] == []
    # most tracked frames after initialisation are held by a zero-velocity prior (measured 33
    # of 36; tracking every frame, 55 of 74 with the old IMU model)
    tracked = result["frames"] - (result["init"]["frame"] + 1) - result["skipped_frames"]
    assert result["zero_velocity_frames"] > 0.6 * tracked > 10
    p = result["p_wb"]
    assert len(p) == result["frames"] == 95
    assert float(np.linalg.norm(p - p[0], axis=1).max()) < 0.02
