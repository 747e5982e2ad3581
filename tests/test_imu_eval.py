"""scripts/imu_eval.py on a short real slice, and the evaluation helpers it relies on."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import EUROC_IMU_GT, load_script, require

from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.errors import EvaluationError
from avio.eval import imu_bias as ev

SEQ = "V1_02_medium"


@pytest.fixture(scope="module")
def seq():  # noqa: ANN201
    return require(EUROC_IMU_GT / SEQ)


@pytest.mark.slow
def test_imu_eval_script_on_a_short_slice(seq, tmp_path, capsys) -> None:
    torch.manual_seed(0)
    out = tmp_path / "r" / "imu_eval.json"
    rc = load_script("imu_eval").main(["--data", str(seq), "--json", str(out), "--duration", "4",
                              "--const-seconds", "2", "--no-recursive"])
    assert rc == 0
    data = json.loads(out.read_text())
    r = data["sequences"][SEQ]
    assert r["n_intervals"] == 40 and r["velocity_source"] == "ground truth"
    assert max(r["max_abs_diff_vs_gtsam"].values()) < 1e-9
    models = r["models"]
    assert set(models) == {"zero", "constant", "learned", "oracle"}
    for m in models.values():
        assert all(np.isfinite(m[k]) and m[k] > 0 for k in ("rms_rot_rad", "rms_vel_mps",
                                                            "rms_pos_m"))
    # Real gyro bias (~0.08 rad/s on z) dominates the zero-bias rotation residual.
    assert models["zero"]["rms_rot_rad"] > 3 * models["oracle"]["rms_rot_rad"]
    assert models["constant"]["rms_rot_rad"] < 0.5 * models["zero"]["rms_rot_rad"]
    assert "preint_fwd_bwd_10x10_float32_ms" in data["timing"]
    assert "learned_beats_constant_rms_vel_mps" in data["summary"]
    assert "vs gtsam" in capsys.readouterr().out
    assert not list(out.parent.glob("*.tmp"))


@pytest.mark.slow
def test_constant_fit_recovers_the_dataset_bias(seq) -> None:
    mav = seq / "mav0"
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    params = read_imu_noise(mav / "imu0" / "sensor.yaml")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    kf = ev.keyframe_states(gt, imu, duration_s=6.0)
    ba, bg = ev.constant_bias_fit(kf, params, first_s=6.0)
    # The gyro bias is well observed from 6 s of poses; the accelerometer one less so.
    np.testing.assert_allclose(bg, kf.bg[0], atol=2e-3)
    assert np.linalg.norm(ba - kf.ba[0]) < 0.1


def test_derived_velocity_matches_the_ground_truth_velocity(seq) -> None:
    mav = seq / "mav0"
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    poses_only = type(gt)(gt.t_ns, gt.p_wb, gt.R_wb)
    kf_v = ev.keyframe_states(gt, imu, duration_s=20.0)
    kf_d = ev.keyframe_states(poses_only, imu, duration_s=20.0)
    assert kf_d.velocity_source.startswith("Savitzky-Golay") and kf_d.ba is None
    np.testing.assert_array_equal(kf_v.t_ns, kf_d.t_ns)
    err = np.sqrt(((kf_v.v - kf_d.v) ** 2).sum(1).mean())
    assert err < 0.01  # m/s
    with pytest.raises(EvaluationError, match="keyframes"):
        ev.keyframe_states(gt, imu, start_s=1e6)


def test_gt_position_steps_invalidate_only_the_intervals_they_touch(seq) -> None:
    mav = seq / "mav0"
    imu = read_imu_csv(mav / "imu0" / "data.csv")
    gt = read_groundtruth(mav / "state_groundtruth_estimate0" / "data.csv")
    assert ev.gt_glitch_times(gt).size == 0  # this reference is smooth
    p = gt.p_wb.copy()
    k = 2000
    p[k:] += [0.0, 0.0034, -0.0054]  # a 6 mm step, as MH_03's Leica reference has
    stepped = type(gt)(gt.t_ns, p, gt.R_wb)
    assert ev.gt_glitch_times(stepped).tolist() == gt.t_ns[k - 1:k + 1].tolist()
    kf = ev.keyframe_states(stepped, imu, duration_s=30.0)
    bad = np.nonzero(~kf.valid)[0]
    assert 1 <= bad.size <= 3
    t_bad = kf.t_ns[bad[0]], kf.t_ns[bad[-1] + 1]
    assert t_bad[0] - 60_000_000 <= gt.t_ns[k] <= t_bad[1] + 60_000_000
    params = read_imu_noise(mav / "imu0" / "sensor.yaml")
    r = ev.residuals_at(kf, kf.ba[:-1] if kf.ba is not None else np.zeros(3),
                        kf.bg[:-1] if kf.bg is not None else np.zeros(3), params)
    assert ev.rms(r, kf.valid)["rms_pos_m"] < 0.5 * ev.rms(r)["rms_pos_m"]
