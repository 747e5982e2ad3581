"""Peer rows of the benchmark suite (``avio.eval.peers``): OpenVINS's driver run as a binary,
checked with a fake driver (a Python script that poses the ground truth of a subset of frames
with a known error), the config written from the sequence's calibration, the ATE on the
frames every method poses, the skip note and a failing driver; the real driver when built."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import EUROC_MH01
from helpers.asl import make_asl

from avio.commands.benchmark import main
from avio.data import open_sequence
from avio.data.default_sequence import DEFAULT_PRESET, DEFAULT_SEED
from avio.data.synthetic import generate_sequence
from avio.eval import suite
from avio.eval.metrics import ate
from avio.eval.peers import (
    IMU_YAML,
    IMUCAM_YAML,
    OPENVINS_CONFIG,
    OPENVINS_ENV,
    find_openvins,
    write_openvins_config,
)
from avio.eval.scheduling import call_safely
from avio.eval.trajectory import Trajectory, write_tum

SKIP = 30  # frames the fake driver does not pose (its "initialisation")
N_FRAMES = 60
OFFSET = (1.0, -2.0, 0.5)  # a constant shift of the fake driver's poses: SE(3) removes it
NOISE_M = 0.01  # per-axis noise of the fake driver's positions

# The fake asl_driver: the ground truth at every image from the SKIP-th on, shifted by OFFSET
# plus seeded noise, as TUM lines; then RESULT lines as the real driver prints them. Exit status
# FAKE_RC (and no poses) when that variable is set.
FAKE_DRIVER = f'''#!{sys.executable}
import os, sys
import numpy as np
root, config, out = sys.argv[1:4]
if os.environ.get("FAKE_RC"):
    print("cannot read IMU csv under " + root, file=sys.stderr)
    sys.exit(int(os.environ["FAKE_RC"]))
mav0 = root + "/mav0/"
assert os.path.isfile(os.path.join(os.path.dirname(config), "{IMUCAM_YAML}"))
cam = np.loadtxt(mav0 + "cam0/data.csv", delimiter=",", usecols=0, dtype=np.int64, ndmin=1)
gt = np.loadtxt(mav0 + "state_groundtruth_estimate0/data.csv", delimiter=",", ndmin=2)
rng = np.random.default_rng(0)
with open(out, "w") as f:
    for t in cam[{SKIP}:]:
        g = gt[np.argmin(np.abs(gt[:, 0] - t))]
        p = g[1:4] + np.array({OFFSET}) + rng.normal(0.0, {NOISE_M}, 3)
        w, x, y, z = g[4:8]
        f.write(f"{{t // 10**9}}.{{t % 10**9:09d}} {{p[0]:.9f}} {{p[1]:.9f}} {{p[2]:.9f}} "
                f"{{x:.9f}} {{y:.9f}} {{z:.9f}} {{w:.9f}}\\n")
print(f"RESULT images={{len(cam)}} fed={{len(cam)}} rate_dropped=0 no_imu_after=0 "
      f"poses_written={{len(cam) - {SKIP}}}")
print("RESULT init: first initialised output at t=1.5 s (1.50 s after first image); init")
print(f"RESULT wall=2.000 s  fps={{len(cam) / 2:.2f}} (images fed / wall)  estimator_only=1.0 s")
'''

ESTIMATOR = ('%YAML:1.0\nverbosity: "INFO"\ngravity_mag: 9.81 # magnitude of gravity\n'
             'max_cameras: 1\nrelative_config_imu: "kalibr_imu_chain.yaml"\n'
             'relative_config_imucam: "kalibr_imucam_chain.yaml"\n')
IMU_CHAIN = ("%YAML:1.0\n\nimu0:\n  accelerometer_noise_density: 2.0000e-3  # white noise\n"
             "  accelerometer_random_walk: 3.0000e-3\n  gyroscope_noise_density: 1.6968e-04\n"
             "  gyroscope_random_walk: 1.9393e-05\n  rostopic: /imu0\n  update_rate: 200.0\n"
             '  model: "kalibr"\n')
INTRINSICS = [51.25, 50.75, 31.5, 23.5]
DISTORTION = [0.012, -0.003, 0.0004, -0.0002]


def _fake_driver(folder: Path) -> Path:
    """An executable fake driver with a minimal OpenVINS config folder beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    exe = folder / "asl_driver"
    exe.write_text(FAKE_DRIVER)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    cfg = folder / OPENVINS_CONFIG
    cfg.mkdir()
    (cfg / "estimator_config.yaml").write_text(ESTIMATOR)
    (cfg / IMU_YAML).write_text(IMU_CHAIN)
    (cfg / IMUCAM_YAML).write_text("%YAML:1.0\ncam0:\n  intrinsics: [458.654, 457.296, 1, 2]\n")
    return exe


def _values(node: cv2.FileNode) -> object:
    """An OpenCV YAML node as Python: nested lists of floats, a number or a string."""
    if node.isSeq():
        return [_values(node.at(i)) for i in range(node.size())]
    return node.string() if node.isString() else node.real()


def _yaml(path: Path, top: str) -> dict:
    """The keys under ``top`` of an OpenCV YAML file, read as OpenVINS reads them."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # alive while its nodes are read
    node = fs.getNode(top)
    out = {k: _values(node.getNode(k)) for k in node.keys()}
    fs.release()
    return out


def _helix(t_s: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(t_s), np.sin(1.3 * t_s), 0.3 * t_s], axis=1)


def _sequence(root: Path) -> Path:
    """A 3-s ASL folder with non-EuRoC intrinsics, distortion and IMU noise and a helix as
    its ground truth (a straight line leaves alignments degenerate)."""
    make_asl(root, n_frames=N_FRAMES, width=64, height=48, distortion=DISTORTION)
    mav0 = root / "mav0"
    text = (mav0 / "cam0" / "sensor.yaml").read_text()
    (mav0 / "cam0" / "sensor.yaml").write_text(
        text.replace("intrinsics: [51.2, 51.2, 31.5, 23.5]", f"intrinsics: {INTRINSICS}"))
    (mav0 / "imu0" / "sensor.yaml").write_text(
        "sensor_type: imu\nrate_hz: 200\ngyroscope_noise_density: 2.5e-04\n"
        "gyroscope_random_walk: 3.5e-05\naccelerometer_noise_density: 4.5e-3\n"
        "accelerometer_random_walk: 5.5e-3\n")
    gt_csv = mav0 / "state_groundtruth_estimate0" / "data.csv"
    t = np.loadtxt(gt_csv, delimiter=",", usecols=0, dtype=np.int64, skiprows=1)
    p = _helix((t - t[0]) * 1e-9)
    gt_csv.write_text("#timestamp,p,q\n" + "".join(
        f"{ti},{x:.9f},{y:.9f},{z:.9f},1.0,0.0,0.0,0.0\n" for ti, (x, y, z) in zip(t, p,
                                                                              strict=True)))
    return root


@pytest.fixture
def seq_dir(tmp_path: Path) -> Path:
    return _sequence(tmp_path / "tiny")


class _PeerOrFake:
    """A scheduler (in this process) that runs peer trials for real and poses avio's trials
    from the ground truth: 0.5 m off on the first SKIP frames, exact after them."""

    def run(self, fn, tasks):  # noqa: ANN001, ANN201 - the Scheduler protocol
        for i, t in enumerate(tasks):
            if suite.METHODS[t.method].peer is not None:
                reply = call_safely(suite.run_peer_trial, t)
                yield i, (reply.get("value"), reply.get("error"))
                continue
            with open_sequence(t.path) as seq:
                times = seq.frame_times_ns
                gt = seq.groundtruth
            p = gt.p_wb[np.searchsorted(gt.t_ns, times)].copy()
            p[:SKIP] += [0.5, 0.0, 0.0]
            R = np.repeat(np.eye(3)[None], len(times), axis=0)
            path = Path(t.trajectory_dir) / t.trajectory_name()
            write_tum(path, times, p, R)
            gt_traj = Trajectory.from_groundtruth(gt)
            yield i, ({**t.key(), "status": "ok", "fps": 5.0, "peak_rss_mb": 100.0,
                       "ate_se3_m": ate(times, p, R, gt_traj)["rmse"], "ate_sim3_m": None,
                       "stage_ms": {}, "trajectory": str(path)}, None)


def _run(tmp_path: Path, seq: Path, peer: Path, methods: list[str]) -> dict:
    seqs = [suite.SuiteSequence("tiny", str(seq), "user")]
    out = tmp_path / "bench"
    trials = suite.plan_trials(methods, seqs, 1, trajectory_dir=str(out / "trajectories"),
                               peers={"openvins": str(peer)})
    info = {"suite": "quick", "methods": methods, "sequences": [{"name": "tiny"}],
            "trials": 1, "seeds": [0], "max_frames": None, "threads": 2, "device": "cpu",
            "notes": [], "machine": {"cpus": 2, "load_avg": [0.0, 0.0, 0.0]}}
    return suite.run_suite(trials, out, _PeerOrFake(), info)


def test_peer_row_is_scored_and_the_common_frames_ate_uses_only_the_shared_frames(
        tmp_path: Path, seq_dir: Path):
    doc = _run(tmp_path, seq_dir, _fake_driver(tmp_path / "peer"), ["ours", "openvins"])
    runs = {r["method"]: r for r in doc["runs"]}
    ov, ours = runs["openvins"], runs["ours"]
    assert ov["status"] == "ok", ov
    # scored like every row: SE(3) ATE of the noise alone (the offset is aligned away)
    assert ov["posed_frames"] == N_FRAMES - SKIP and ov["frames"] == N_FRAMES
    assert 0.5 * NOISE_M < ov["ate_se3_m"] < 3 * NOISE_M
    assert ov["ate_se3_from_init_m"] == ov["ate_se3_m"]
    assert ov["fps"] == N_FRAMES / 2 and ov["wall_s"] == 2.0 and ov["init_after_s"] == 1.5
    assert ov["peak_rss_mb"] > 1
    saved = tmp_path / "bench" / "trajectories" / "openvins_tiny_seed0.txt"
    assert Path(ov["trajectory"]).resolve() == saved.resolve() and saved.is_file()
    # the common frames: those the fake driver poses; avio's 0.5-m error before them is out
    assert doc["common_frames"] == [{"sequence": "tiny", "seed": 0,
                                     "methods": ["ours", "openvins"],
                                     "frames": N_FRAMES - SKIP, "tolerance_s": 0.01}]
    assert ours["common_frames"] == ov["common_frames"] == N_FRAMES - SKIP
    assert ours["ate_se3_m"] > 0.1 and ours["ate_common_se3_m"] < 1e-6
    assert ov["ate_common_se3_m"] == pytest.approx(ov["ate_se3_m"])
    agg = {a["method"]: a for a in doc["aggregates"]}
    assert agg["openvins"]["ate_common_se3_m"]["median"] == ov["ate_common_se3_m"]
    md = (tmp_path / "bench" / "benchmark.md").read_text()
    assert "## ATE RMSE [m] on the frames every method poses" in md
    assert f"| *frames every method poses* | | {N_FRAMES - SKIP} | |" in md
    assert f"| openvins | VIO, SE(3) | {ov['ate_common_se3_m']:.3f} |" in md
    assert "OpenVINS monocular" in md
    # the config it ran with: the sequence's intrinsics, distortion, size, T_bc and IMU noise
    cfg = tmp_path / "bench" / "peers" / "openvins_tiny_seed0" / "config"
    assert Path(ov["peer_config"]).resolve() == cfg.resolve()
    cam = _yaml(cfg / IMUCAM_YAML, "cam0")
    assert cam["intrinsics"] == INTRINSICS and cam["distortion_coeffs"] == DISTORTION
    assert cam["distortion_model"] == "radtan" and cam["resolution"] == [64, 48]
    with open_sequence(seq_dir) as seq:
        assert np.array_equal(cam["T_imu_cam"], seq.T_bc)
    imu = _yaml(cfg / IMU_YAML, "imu0")
    assert [imu[k] for k in ("gyroscope_noise_density", "gyroscope_random_walk",
                             "accelerometer_noise_density", "accelerometer_random_walk")] == [
        2.5e-04, 3.5e-05, 4.5e-3, 5.5e-3]
    assert "# white noise" in (cfg / IMU_YAML).read_text()  # the file's comments are kept


def test_common_times_match_within_the_tolerance_once_per_pose():
    a = np.array([0, 50, 100, 150, 200]) * 1_000_000
    b = a[1:] + 4_000_000  # 4 ms later, no first frame
    c = np.array([0, 50, 120, 150, 200]) * 1_000_000  # its third frame 20 ms off
    np.testing.assert_array_equal(suite.common_times([a, b, c]),
                                  np.array([54, 154, 204]) * 1_000_000)
    dense = np.arange(0, 100, 5) * 1_000_000  # 5 ms apart: two of them match one pose of a
    assert len(suite.common_times([a[:2], dense])) == 2


def test_driver_failure_fails_that_trial_only(tmp_path: Path, seq_dir: Path,
                                              monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("FAKE_RC", "3")
    doc = _run(tmp_path, seq_dir, _fake_driver(tmp_path / "peer"), ["ours", "openvins"])
    runs = {r["method"]: r for r in doc["runs"]}
    assert runs["ours"]["status"] == "ok" and runs["ours"]["common_frames"] is None
    assert runs["openvins"]["status"] == "failed"
    assert runs["openvins"]["error"] == ("EvaluationError: openvins driver failed (exit status "
                                         f"3): cannot read IMU csv under {seq_dir}")
    assert doc["common_frames"] == []
    md = (tmp_path / "bench" / "benchmark.md").read_text()
    assert "- openvins x tiny seed 0: EvaluationError: openvins driver failed" in md
    assert "on the frames every method poses" not in md


def test_no_peer_skips_the_row_with_a_note(tmp_path: Path, capsys: pytest.CaptureFixture,
                                           monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv(OPENVINS_ENV, raising=False)
    assert find_openvins()[1].startswith("openvins skipped: no peer binary given")
    folder = tmp_path / "seq"
    folder.mkdir()
    out = tmp_path / "bench"
    assert main(["--suite", "quick", "--out", str(out), "--data", str(folder), "--sequences",
                 "seq", "--methods", "openvins"]) == 0
    err = capsys.readouterr().err
    assert "note: openvins skipped: no peer binary given (--peer-openvins PATH" in err
    doc = json.loads((out / "benchmark.json").read_text())
    assert doc["methods"] == [] and doc["runs"] == []
    assert "- openvins skipped: no peer binary given" in (out / "benchmark.md").read_text()
    text = tmp_path / "not_a_binary"
    text.write_text("")
    monkeypatch.setenv(OPENVINS_ENV, str(text))
    assert find_openvins()[1].startswith("openvins skipped: not_a_binary is not an executable")
    exe = _fake_driver(tmp_path / "peer")
    assert find_openvins(str(exe)) == (exe, None)  # the option wins over the variable


@pytest.mark.slow  # one trial in a fresh process (imports torch): ~10 s
def test_cli_runs_the_fake_peer_in_a_fresh_process(tmp_path: Path, seq_dir: Path,
                                                   capsys: pytest.CaptureFixture):
    out = tmp_path / "bench"
    assert main(["--suite", "quick", "--out", str(out), "--data", str(seq_dir), "--sequences",
                 "tiny", "--methods", "openvins", "--peer-openvins",
                 str(_fake_driver(tmp_path / "peer")), "--max-frames", "50"]) == 0
    doc = json.loads((out / "benchmark.json").read_text())
    (run,) = doc["runs"]
    assert run["status"] == "ok" and run["pid"] != os.getpid(), run
    assert run["frames"] == 50 and run["posed_frames"] == 50 - SKIP  # --max-frames: a prefix
    assert doc["peers"]["openvins"]["binary"] == "asl_driver"
    assert "openvins" in (out / "benchmark.md").read_text()


def _real_driver() -> Path:
    exe, _ = find_openvins(os.environ.get(OPENVINS_ENV)
                           or str(Path.home() / ".cache" / "avio-peers" / "asl_driver"))
    if exe is None:
        pytest.skip("OpenVINS driver not built ($AVIO_PEER_OPENVINS or "
                    "~/.cache/avio-peers/asl_driver)")
    return exe


def test_config_written_for_mh01_has_the_shipped_euroc_values(tmp_path: Path):
    exe = _real_driver()
    if not EUROC_MH01.exists():
        pytest.skip("MH_01 not available")
    src = exe.parent / OPENVINS_CONFIG
    with open_sequence(EUROC_MH01) as seq:
        write_openvins_config(src, tmp_path / "cfg", seq.calibration, seq.T_bc, seq.imu_noise)
    for name, top in ((IMUCAM_YAML, "cam0"), (IMU_YAML, "imu0")):
        ours, shipped = _yaml(tmp_path / "cfg" / name, top), _yaml(src / name, top)
        for k, v in ours.items():  # all but cam_overlaps, which OpenVINS does not read
            assert v == shipped[k], (name, k)
    ours, shipped = ((d / "estimator_config.yaml").read_text() for d in (tmp_path / "cfg", src))
    assert ours == shipped  # gravity_mag rewritten with the same 9.81


@pytest.mark.slow  # renders 6 s of the default sequence (~15 s), OpenVINS runs it in ~1 s
def test_real_openvins_on_a_short_synthetic_sequence(tmp_path: Path):
    exe = _real_driver()
    # The default sequence's first 6 s (OpenVINS initialises at about 3.9 s: the platform
    # starts still, too gently for its static initialisation, and the 4-s room never does).
    seq = tmp_path / "default_6s"
    generate_sequence(seq, DEFAULT_PRESET, 6.0, seed=DEFAULT_SEED, progress=False)
    t = suite.Trial("openvins", "default", str(seq), 0, trajectory_dir=str(tmp_path / "tr"),
                    peer=str(exe))
    row = suite.run_peer_trial(t)
    assert row["status"] == "ok" and row["fps"] > 0 and row["frames"] == 120, row
    assert 10 < row["posed_frames"] < 120 and row["ate_se3_m"] < 0.05
    with open_sequence(seq) as s:
        calib = s.calibration
    cam = _yaml(tmp_path / "peers" / "openvins_default_seed0" / "config" / IMUCAM_YAML, "cam0")
    assert cam["intrinsics"] == [calib.fx, calib.fy, calib.cx, calib.cy]
    assert cam["resolution"] == [calib.width, calib.height]
