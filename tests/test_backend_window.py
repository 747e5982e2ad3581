"""Window save/load round trip, bad files, and dropping the oldest keyframe."""

from __future__ import annotations

import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from avio.backend.gtsam_window import _factor_pim, make_pim
from avio.backend.marginalization import drop_oldest
from avio.backend.window import (
    ImuConfig,
    MarginalPrior,
    load_window,
    merge_out_keyframe,
    save_window,
)
from avio.data.types import ImuNoise
from avio.errors import DataError
from avio.eval.synthetic_windows import WindowPreset, make_synthetic_window

SMALL = WindowPreset(4, 5, 3)


def _with_prior():
    w = make_synthetic_window(3, SMALL)
    rng = np.random.default_rng(0)
    frames = np.array([0, 1])
    w.prior = MarginalPrior(frames, rng.normal(size=(20, 30)), rng.normal(size=20),
                            w.R_wb[:2].copy(), w.t_wb[:2].copy(), w.v_w[:2].copy(),
                            w.bias_acc[:2].copy(), w.bias_gyro[:2].copy())
    return w


def test_round_trip_is_exact(tmp_path: Path) -> None:
    w = _with_prior()
    path = tmp_path / "sub" / "w.npz"
    save_window(w, path)
    assert [p.name for p in path.parent.iterdir()] == ["w.npz"]  # no temp file left
    r = load_window(path)
    for name in ("R_wb", "t_wb", "inv_depth", "edge_patch", "target_uv", "imu_acc", "imu_mask"):
        np.testing.assert_array_equal(getattr(r, name), getattr(w, name))
    assert r.edge_patch.dtype == np.int64 and r.imu_mask.dtype == bool
    assert r.imu == w.imu
    np.testing.assert_array_equal(r.prior.A, w.prior.A)
    np.testing.assert_array_equal(r.prior.frames, w.prior.frames)


def test_bad_files_raise_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        load_window(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(DataError, match="junk.npz"):
        load_window(junk)
    w = make_synthetic_window(1, SMALL)
    good = tmp_path / "good.npz"
    save_window(w, good)
    with np.load(good) as z:
        data = {k: z[k] for k in z.files}
    bad = dict(data)
    del bad["target_uv"]
    np.savez(tmp_path / "lacks.npz", **bad)
    with pytest.raises(DataError, match="target_uv"):
        load_window(tmp_path / "lacks.npz")
    bad = dict(data, weight=data["weight"][:-1])
    np.savez(tmp_path / "shape.npz", **bad)
    with pytest.raises(DataError, match="weight"):
        load_window(tmp_path / "shape.npz")
    bad = dict(data, format_version=np.array(99))
    np.savez(tmp_path / "version.npz", **bad)
    with pytest.raises(DataError, match="version"):
        load_window(tmp_path / "version.npz")
    bad = dict(data, edge_dst=data["edge_dst"] + 10)
    np.savez(tmp_path / "index.npz", **bad)
    with pytest.raises(DataError, match="edge_dst"):
        load_window(tmp_path / "index.npz")
    assert zipfile.is_zipfile(good)


def test_drop_oldest_reindexes_consistently() -> None:
    w = make_synthetic_window(2, SMALL)
    d = drop_oldest(w)
    d.validate()
    assert d.n_frames == w.n_frames - 1
    assert d.imu_acc.shape[0] == w.imu_acc.shape[0] - 1
    np.testing.assert_array_equal(d.imu_acc, w.imu_acc[1:])
    kept = np.nonzero(w.patch_frame != 0)[0]
    np.testing.assert_array_equal(d.inv_depth, w.inv_depth[kept])
    # every surviving edge is an original edge, re-indexed
    orig = {(int(kept[p]), int(j) + 1, tuple(t)) for p, j, t in
            zip(d.edge_patch, d.edge_dst, d.target_uv, strict=True)}
    ref = {(int(p), int(j), tuple(t)) for p, j, t in
           zip(w.edge_patch, w.edge_dst, w.target_uv, strict=True)
           if w.patch_frame[p] != 0 and j != 0}
    assert orig == ref


def test_merge_out_keyframe_re_preintegrates_the_raw_samples() -> None:
    w = make_synthetic_window(5, WindowPreset(5, 4, 3))
    m = merge_out_keyframe(w, 2)
    assert m.n_frames == 4 and m.imu_acc.shape[0] == 3
    assert m.imu_mask[1].sum() == w.imu_mask[1].sum() + w.imu_mask[2].sum()
    # The merged interval's preintegration equals integrating both raw intervals in a row.
    ref = make_pim(w, 1)
    for n in np.nonzero(w.imu_mask[2])[0]:
        ref.integrateMeasurement(w.imu_acc[2, n], w.imu_gyro[2, n], float(w.imu_dt[2, n]))
    got = make_pim(m, 1)
    np.testing.assert_allclose(got.preintegrated(), ref.preintegrated(), atol=1e-14)
    assert abs(got.deltaTij() - ref.deltaTij()) < 1e-12
    assert (m.patch_frame == 2).sum() == (w.patch_frame == 3).sum()
    assert m.n_patches == w.n_patches - (w.patch_frame == 2).sum()
    assert not np.isin(m.edge_dst, [4]).any()
    with pytest.raises(ValueError):
        merge_out_keyframe(w, 0)


def test_factors_share_the_preintegration_of_equal_intervals() -> None:
    """The graph builder integrates an interval once while its samples and predicted bias stay
    the same: the shared object equals a fresh ``make_pim``; another bias gives another."""
    w = make_synthetic_window(3, SMALL)
    a, b = _factor_pim(w, 1), _factor_pim(w.copy(), 1)
    assert a is b and a is not make_pim(w, 1)
    np.testing.assert_array_equal(a.preintegrated(), make_pim(w, 1).preintegrated())
    np.testing.assert_array_equal(a.preintMeasCov(), make_pim(w, 1).preintMeasCov())
    assert _factor_pim(w, 1, combined=True) is not a
    moved = w.copy()
    moved.bias_pred_acc = moved.bias_pred_acc + 0.01
    c = _factor_pim(moved, 1)
    assert c is not a
    np.testing.assert_array_equal(c.preintegrated(), make_pim(moved, 1).preintegrated())


def test_imu_config_round_trips_and_old_layout_loads(tmp_path: Path) -> None:
    w = make_synthetic_window(2, SMALL)
    w.imu = ImuConfig(noise=ImuNoise(acc_noise_density=0.011, gyro_noise_density=0.0012,
                                     acc_random_walk=0.0013, gyro_random_walk=1.4e-5,
                                     integration_sigma=2e-4, gravity=9.79, rate_hz=400.0),
                      bias_prior_sigma_acc=0.03, bias_prior_sigma_gyro=0.004)
    path = tmp_path / "w.npz"
    save_window(w, path)
    assert load_window(path).imu == w.imu
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    # Before ImuConfig held an ImuNoise: 8 values, no rate_hz (loads with the default rate).
    np.savez(tmp_path / "old.npz", **dict(data, imu_config=data["imu_config"][:8]))
    assert load_window(tmp_path / "old.npz").imu == replace(
        w.imu, noise=replace(w.imu.noise, rate_hz=200.0))
    bad = data["imu_config"].copy()
    bad[1] = -1.0
    np.savez(tmp_path / "bad.npz", **dict(data, imu_config=bad))
    with pytest.raises(DataError, match="bad.npz.*gyro_noise_density"):
        load_window(tmp_path / "bad.npz")
    np.savez(tmp_path / "short.npz", **dict(data, imu_config=bad[:5]))
    with pytest.raises(DataError, match="imu_config"):
        load_window(tmp_path / "short.npz")
