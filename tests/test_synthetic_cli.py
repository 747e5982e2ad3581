"""Synthetic generator: ASL layout, determinism, knobs, and the command-line script."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from helpers import load_script

from avio.data.csv_io import read_groundtruth, read_imu_csv, read_yaml
from avio.data.synthetic import generate_sequence
from avio.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
TINY = {"width": 64, "height": 40, "texture_size": 64, "texture_set": "brick,grass,moon"}


def _digest(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` keyed by relative path."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_is_euroc_asl(tmp_path):
    s = generate_sequence(tmp_path / "seq", "euroc_like", 1.0, seed=2, progress=False, **TINY)
    mav = tmp_path / "seq" / "mav0"
    assert s["frames"] == 20 and s["imu_samples"] == 231
    lines = (mav / "cam0" / "data.csv").read_text().splitlines()
    assert lines[0] == "#timestamp [ns],filename" and len(lines) == 21
    t0, name = lines[1].split(",")
    assert name == f"{t0}.png" and (mav / "cam0" / "data" / name).is_file()
    assert (mav / "depth0" / "data.csv").read_text() == (mav / "cam0" / "data.csv").read_text()
    assert len(list((mav / "depth0" / "data").glob("*.png"))) == 20
    cam = read_yaml(mav / "cam0" / "sensor.yaml")
    for key in ("sensor_type", "T_BS", "rate_hz", "resolution", "camera_model", "intrinsics",
                "distortion_model", "distortion_coefficients"):
        assert key in cam
    assert cam["rate_hz"] == 20 and cam["camera_model"] == "pinhole"
    assert cam["T_BS"]["rows"] == 4 and len(cam["T_BS"]["data"]) == 16
    imu_head = (mav / "imu0" / "data.csv").read_text().splitlines()[0]
    assert imu_head.startswith("#timestamp [ns],w_RS_S_x [rad s^-1]")
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    assert np.all(np.diff(imu.t_ns) == 5_000_000)
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    assert gt.has_biases and np.array_equal(gt.t_ns, imu.t_ns)
    # Frames sit on IMU samples, with IMU 0.1 s before the first and after the last frame.
    t_frames = np.array([int(ln.split(",")[0]) for ln in lines[1:]])
    assert np.all(np.isin(t_frames, imu.t_ns))
    assert t_frames[0] - imu.t_ns[0] == 100_000_000 and imu.t_ns[-1] - t_frames[-1] == 100_000_000
    cfg = yaml.safe_load((mav / "synthetic.yaml").read_text())
    assert cfg["preset"] == "euroc_like" and cfg["seed"] == 2 and cfg["knobs"]["width"] == 64


@pytest.mark.slow
def test_same_seed_same_bytes_any_workers(tmp_path):
    kn = dict(TINY, image_noise=2.0, light_change=0.3, exposure_ms=8.0)
    generate_sequence(tmp_path / "a", "tumvi_like", 1.0, seed=4, progress=False, **kn)
    generate_sequence(tmp_path / "b", "tumvi_like", 1.0, seed=4, progress=False, workers=2, **kn)
    generate_sequence(tmp_path / "c", "tumvi_like", 1.0, seed=5, progress=False, **kn)
    da, db, dc = _digest(tmp_path / "a"), _digest(tmp_path / "b"), _digest(tmp_path / "c")
    assert da == db
    assert len(da) == 20 * 2 + 8  # frames, depth maps, 8 csv/yaml files
    changed = [k for k in da if da[k] != dc.get(k)]
    assert "mav0/imu0/data.csv" in changed and len(changed) > 40


def test_regenerating_from_synthetic_yaml_reproduces(tmp_path):
    generate_sequence(tmp_path / "a", "euroc_like", 0.5, seed=9, progress=False, **TINY)
    cfg = yaml.safe_load((tmp_path / "a" / "mav0" / "synthetic.yaml").read_text())
    generate_sequence(tmp_path / "b", cfg["preset"], cfg["seconds"], cfg["seed"],
                      progress=False, **cfg["knobs"])
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")


def test_domain_shift_knobs_change_the_images(tmp_path):
    base = generate_sequence(tmp_path / "a", "euroc_like", 0.5, seed=1, progress=False,
                             image_noise=0.0, **TINY)
    dark = generate_sequence(tmp_path / "b", "euroc_like", 0.5, seed=1, progress=False,
                             image_noise=0.0, light_level=0.5, **TINY)
    assert dark["mean_intensity"] == pytest.approx(0.5 * base["mean_intensity"], rel=0.05)
    # Same geometry: the IMU and the depth do not depend on the lighting.
    for sub in ("imu0/data.csv", "state_groundtruth_estimate0/data.csv"):
        assert (tmp_path / "a/mav0" / sub).read_bytes() == (tmp_path / "b/mav0" / sub).read_bytes()


def test_bad_input_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match="unknown knobs"):
        generate_sequence(tmp_path / "x", "euroc_like", 1.0, colour=True)
    with pytest.raises(ConfigError, match="unknown preset"):
        generate_sequence(tmp_path / "x", "kitti_like", 1.0)
    with pytest.raises(ConfigError, match="vignetting"):
        generate_sequence(tmp_path / "x", "euroc_like", 1.0, vignetting=1.5)
    with pytest.raises(ConfigError, match="unknown scene"):
        generate_sequence(tmp_path / "x", "euroc_like", 1.0, scene="forest", **{
            k: v for k, v in TINY.items() if k != "scene"})
    (tmp_path / "exists").mkdir()
    with pytest.raises(ConfigError, match="exists"):
        generate_sequence(tmp_path / "exists", "euroc_like", 1.0)
    assert not list(tmp_path.glob(".*tmp*"))


@pytest.mark.parametrize("scene", ["room", "hall", "corridor", "random"])
def test_every_scene_renders_full_coverage(tmp_path, scene):
    s = generate_sequence(tmp_path / scene, "euroc_like", 0.3, seed=3, progress=False,
                          scene=scene, **TINY)
    mav = tmp_path / scene / "mav0"
    for p in sorted((mav / "depth0" / "data").glob("*.png")):
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        assert (d > 0).mean() == 1.0  # closed scenes: every ray hits a surface
    assert 20 < s["mean_intensity"] < 230


@pytest.mark.slow
def test_cli_prints_summary(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, str(REPO / "scripts" / "make_synthetic.py"), "--out", str(out),
           "--preset", "tumvi_like", "--seconds", "1", "--seed", "3", "--width", "64",
           "--height", "40", "--texture-size", "64", "--scene", "corridor"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["frames"] == 20 and summary["render_fps"] > 0
    assert summary["scene"] == "corridor" and summary["path_length_m"] >= 0
    assert "render" in res.stderr  # tqdm progress bar
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    assert again.returncode == 2 and "exists" in again.stderr


def test_shorter_sequence_is_a_prefix_of_a_longer_one(tmp_path):
    kn = dict(TINY, image_noise=1.0)
    generate_sequence(tmp_path / "short", "euroc_like", 1.0, seed=6, progress=False, **kn)
    generate_sequence(tmp_path / "long", "euroc_like", 2.0, seed=6, progress=False, **kn)
    for sub in ("imu0/data.csv", "state_groundtruth_estimate0/data.csv", "cam0/data.csv"):
        short = (tmp_path / "short/mav0" / sub).read_text().splitlines()
        long = (tmp_path / "long/mav0" / sub).read_text().splitlines()
        assert len(long) > len(short) and long[: len(short)] == short
    names = sorted(p.name for p in (tmp_path / "short/mav0/cam0/data").iterdir())
    for name in names:
        for sub in ("cam0", "depth0"):
            a = (tmp_path / "short/mav0" / sub / "data" / name).read_bytes()
            assert a == (tmp_path / "long/mav0" / sub / "data" / name).read_bytes()


def test_rotation_burst_knobs_and_a_frame_limit(tmp_path):
    args = ["--out", "o", "--rotation-burst-deg", "45", "--rotation-burst-s", "0.3",
            "--rotation-burst-at-s", "0.2"]
    cfg, _ = load_script("make_synthetic").parse_args(args)
    burst = {"rotation_burst_deg": 45.0, "rotation_burst_s": 0.3, "rotation_burst_at_s": 0.2}
    assert {k: getattr(cfg.knobs, k) for k in burst} == burst
    s = generate_sequence(tmp_path / "a", "euroc_like", 0.5, seed=9, progress=False, frames=4,
                          **TINY, **burst)
    mav = tmp_path / "a" / "mav0"
    assert s["frames"] == 4 and len(list((mav / "cam0" / "data").iterdir())) == 4
    assert len((mav / "cam0" / "data.csv").read_text().splitlines()) == 1 + 4
    assert len((mav / "imu0" / "data.csv").read_text().splitlines()) == 1 + 131  # all 0.5 s
    cfg = yaml.safe_load((mav / "synthetic.yaml").read_text())
    assert cfg["seconds"] == 0.5 and cfg["knobs"]["rotation_burst_deg"] == 45.0
    # The whole sequence: the same IMU and the same first frames.
    generate_sequence(tmp_path / "b", cfg["preset"], cfg["seconds"], cfg["seed"],
                      progress=False, **cfg["knobs"])
    da, db = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert len(db) == len(da) + 2 * 6
    assert all(db[k] == v for k, v in da.items() if not k.endswith("data.csv")
               or k.startswith("mav0/imu0") or k.startswith("mav0/state"))
    # Without a burst, synthetic.yaml records no burst knob (the bytes of before).
    generate_sequence(tmp_path / "c", "euroc_like", 0.2, seed=9, progress=False, **TINY)
    assert "rotation_burst_s" not in (tmp_path / "c" / "mav0" / "synthetic.yaml").read_text()
    for bad in (0, 11):
        with pytest.raises(ConfigError, match="frames must lie in"):
            generate_sequence(tmp_path / "x", "euroc_like", 0.5, frames=bad, **TINY)
