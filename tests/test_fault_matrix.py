"""Fault injection and the fault matrix (issue 18): every fault reaches the data layer as
expected, the originals are never touched, and the reduced matrix (the main job run as a
subprocess on faulted copies of a short synthetic sequence) passes every row."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script

from avio.config_io import load_config
from avio.data import open_sequence
from avio.data.csv_io import read_imu_csv
from avio.data.synthetic import generate_sequence
from avio.errors import AvioError
from avio.eval.faults import CLEAR_ERROR, FAULTS, Fault, NotFeasibleError, copy_sequence
from avio.learning.checkpoint import load_frontend
from avio.vio.visual_inertial import VioConfig

AT = 40  # the short sequence stands still for 1.5 s (30 frames), then moves
#: Frames the sequence exposes after each fault that changes the count (66 otherwise).
FRAMES = {"missing image": 65, "truncated image": 65, "corrupt image": 65, "dropped frame": 65,
          "duplicated timestamp": 65, "standing still": 126}


@pytest.fixture(scope="module")
def short_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "short"
    generate_sequence(out, "euroc_like", 3.3, seed=21, progress=False, width=376, height=240)
    return out


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _open_as_the_run_does(args: list[str], data: Path) -> int:
    """What run_sequence reads before tracking: config, weights, the sequence; its length."""
    if "--config" in args:
        load_config(args[args.index("--config") + 1], VioConfig)
    if "--weights" in args:
        load_frontend(args[args.index("--weights") + 1])
    calib = args[args.index("--calib") + 1] if "--calib" in args else None
    with open_sequence(data, calib=calib) as seq:
        for i in range(len(seq)):
            assert np.isfinite(seq.frame(i).imu.acc).all()
        return len(seq)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_fault_reaches_the_data_layer_as_expected(short_seq: Path, tmp_path: Path,
                                                  fault: Fault) -> None:
    inj = fault.inject(copy_sequence(short_seq, tmp_path / "s"), AT)
    if fault.expected == CLEAR_ERROR:
        with pytest.raises(AvioError) as info:
            _open_as_the_run_does(inj.args, inj.data)
        assert inj.culprit is not None and inj.culprit.name in str(info.value)
        assert "\n" not in str(info.value)
    else:
        assert _open_as_the_run_does(inj.args, inj.data) == FRAMES.get(fault.name, 66)


def test_injection_never_touches_the_original(short_seq: Path, tmp_path: Path) -> None:
    before = _digest(short_seq)
    for k, fault in enumerate(FAULTS):
        fault.inject(copy_sequence(short_seq, tmp_path / f"s{k}", max_frames=50), AT)
    assert _digest(short_seq) == before
    cut = copy_sequence(short_seq, tmp_path / "cut", max_frames=50)
    assert len(open_sequence(cut)) == 50


def test_rotation_burst_re_renders_a_synthetic_copy_only(short_seq: Path,
                                                         tmp_path: Path) -> None:
    root = copy_sequence(short_seq, tmp_path / "s", max_frames=60)
    burst = next(f for f in FAULTS if f.name == "sudden fast rotation")
    inj = burst.inject(root, AT)
    assert inj.note == "90 deg in 0.5 s at t=2.10 s"  # frame 40, 2 s after the first frame
    a = read_imu_csv(short_seq / "mav0" / "imu0" / "data.csv")
    b = read_imu_csv(root / "mav0" / "imu0" / "data.csv")
    assert np.array_equal(a.t_ns, b.t_ns)  # the whole IMU, as in the copy
    t = (a.t_ns - a.t_ns[0]) * 1e-9
    assert np.array_equal(a.gyro[t <= 2.1], b.gyro[t <= 2.1])
    during = (t > 2.1) & (t < 2.6)
    assert np.linalg.norm(b.gyro - a.gyro, axis=1)[during].max() == pytest.approx(5.89, abs=0.01)
    names = sorted(p.name for p in (root / "mav0" / "cam0" / "data").iterdir())
    assert len(names) == 60
    same = [(short_seq / "mav0/cam0/data" / n).read_bytes()
            == (root / "mav0/cam0/data" / n).read_bytes() for n in names]
    assert all(same[:41]) and not any(same[42:])  # frame 40 sits at the burst's start
    other = copy_sequence(short_seq, tmp_path / "real", max_frames=40)
    (other / "mav0" / "synthetic.yaml").unlink()  # as a real recording (EuRoC)
    with pytest.raises(NotFeasibleError, match="not a synthetic sequence"):
        burst.inject(other, AT - 10)


def _matrix(short_seq: Path, out: Path, extra: list[str]) -> list[dict]:
    mod = load_script("fault_matrix")
    rc = mod.main(["--out", str(out), "--data", str(short_seq), "--at", "0.8", *extra])
    rows = json.loads((out / "faults.json").read_text())
    failed = [r for r in rows if not r["pass"]]
    assert not failed, json.dumps(failed, indent=1)
    assert rc == 0
    md = (out / "faults.md").read_text()
    assert f"{len(rows)} of {len(rows)} rows pass" in md
    assert not (out / "work").exists()  # the faulted copies are cleaned up
    return rows


def test_reduced_fault_matrix_passes(short_seq: Path, tmp_path: Path) -> None:
    rows = _matrix(short_seq, tmp_path / "fm", ["--quick", "--max-frames", "42"])
    names = [r["fault"] for r in rows]
    assert names[0] == "none (clean run)" and len(rows) == 1 + sum(f.quick for f in FAULTS)
    kinds = {r["expected"] for r in rows}
    assert kinds == {"clear error", "recovered"}
    for r in rows:
        assert set(r) >= {"fault", "sequence", "expected", "observed", "ate_se3_m",
                          "clean_ate_se3_m", "pass"}


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("AVIO_FULL_FAULT_MATRIX"),
                    reason="every fault as a subprocess run (~4 min on 2 cores), beyond the "
                           "suite's 15-minute budget: set AVIO_FULL_FAULT_MATRIX=1 (the reduced "
                           "matrix above runs always)")
def test_full_fault_matrix_passes_on_a_short_sequence(short_seq: Path, tmp_path: Path) -> None:
    rows = _matrix(short_seq, tmp_path / "fm", [])
    assert len(rows) == 1 + len(FAULTS)


def test_the_matrix_judges_what_a_user_sees(tmp_path: Path) -> None:
    mod = load_script("fault_matrix")
    args = mod.parse_args(["--out", str(tmp_path)])
    culprit = tmp_path / "imu0" / "data.csv"

    def judge(rc: int, stderr: str, out: Path = tmp_path / "none") -> str:
        return mod.classify(mod.RunResult(rc, stderr, out, 1.0), culprit, 0.01, args)[0]

    line = f"error: {culprit}: no data rows"
    assert judge(2, f"default sequence: x\n{line}\n") == "clear error"
    assert judge(2, "Traceback (most recent call last):\n" + line) == "unclear error"
    assert judge(2, line + "\n" + line) == "unclear error"  # two errors
    assert judge(2, "error: other.csv: no data rows") == "unclear error"  # names another file
    assert judge(1, "Traceback ...\nKeyError: 'x'") == "crash (exit 1)"
    run = tmp_path / "run"
    run.mkdir()
    summary = {"tracking": {"frames": 3}, "sequence": {"frames": 3}, "ate_rmse_se3_m": 0.02}
    (run / "summary.json").write_text(json.dumps(summary))
    poses = "".join(f"{t} 0 0 0 0 0 0 1\n" for t in range(3))
    (run / "trajectory.txt").write_text(poses)
    assert judge(0, "", run) == "recovered"  # 0.02 <= 3 x 0.01 + 0.05
    (run / "summary.json").write_text(json.dumps({**summary, "ate_rmse_se3_m": 0.5}))
    assert judge(0, "", run) == "degraded"
    (run / "trajectory.txt").write_text(poses.replace("1\n", "nan\n", 1))
    assert judge(0, "", run) == "incomplete or non-finite trajectory"
    (run / "trajectory.txt").write_text(poses[: poses.rindex("2 ")])  # a frame without a pose
    assert judge(0, "", run) == "incomplete or non-finite trajectory"
    assert mod.passes("degraded", "recovered") and not mod.passes("recovered", "degraded")
