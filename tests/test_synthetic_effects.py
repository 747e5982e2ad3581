"""Synthetic camera effects and scene construction: the domain-shift knobs do what they say."""

from __future__ import annotations

import numpy as np
import pytest

from avio.data.synthetic import effects
from avio.data.synthetic.scene import SCENES, build_scene


def test_light_gain_follows_level_and_sinusoid():
    assert effects.light_gain(3.0, 0.7, 0.0, 8.0) == pytest.approx(0.7)
    assert effects.light_gain(2.0, 1.0, 0.4, 8.0) == pytest.approx(1.4)  # quarter period
    assert effects.light_gain(6.0, 1.0, 0.4, 8.0) == pytest.approx(0.6)


def test_vignetting_mask_falls_off_to_the_corners():
    assert effects.vignetting_mask(64, 48, 0.0) is None
    v = effects.vignetting_mask(64, 48, 0.3)
    assert v[24, 32] == pytest.approx(1.0, abs=1e-3)
    assert v[0, 0] == pytest.approx(0.7, abs=0.015) and v[-1, -1] == pytest.approx(0.7, abs=0.015)
    assert np.all(np.diff(v[24, 32:]) <= 0)


def test_motion_blur_kernel_is_normalised_along_the_flow():
    assert effects.motion_blur_kernel(np.array([0.2, 0.1])) is None
    k = effects.motion_blur_kernel(np.array([6.0, 0.0]))
    assert k.sum() == pytest.approx(1.0)
    rows = np.nonzero(k.sum(1))[0]
    assert len(rows) == 1 and np.count_nonzero(k) >= 6  # one horizontal line
    kd = effects.motion_blur_kernel(np.array([5.0, 5.0]))
    ys, xs = np.nonzero(kd)
    np.testing.assert_array_equal(ys, xs)  # the diagonal


def test_noise_level_and_determinism():
    flat = np.full((200, 200), 128.0, np.float32)
    a = effects.apply_effects(flat, np.random.default_rng(3), 1.0, None, 0.0, None, 4.0)
    b = effects.apply_effects(flat, np.random.default_rng(3), 1.0, None, 0.0, None, 4.0)
    assert a.dtype == np.uint8 and np.array_equal(a, b)
    assert a.astype(float).std() == pytest.approx(4.0, rel=0.05)
    assert a.astype(float).mean() == pytest.approx(128.0, abs=0.1)
    # Darker pixels are less noisy (shot-noise-like), saturation clips.
    dark = effects.apply_effects(flat * 0.25, np.random.default_rng(3), 1.0, None, 0, None, 4.0)
    assert dark.astype(float).std() < 0.8 * a.astype(float).std()
    hot = effects.apply_effects(flat * 3, np.random.default_rng(3), 1.0, None, 0.0, None, 0.0)
    assert np.all(hot == 255)
    clean = effects.apply_effects(flat, np.random.default_rng(3), 0.5, None, 0.0, None, 0.0)
    assert np.all(clean == 64)


def test_blur_smooths_an_edge():
    img = np.zeros((40, 40), np.float32)
    img[:, 20:] = 200.0
    sharp = effects.apply_effects(img, np.random.default_rng(0), 1.0, None, 0.0, None, 0.0)
    soft = effects.apply_effects(img, np.random.default_rng(0), 1.0, None, 2.0, None, 0.0)
    assert np.abs(np.diff(sharp[20].astype(float))).max() == 200
    assert np.abs(np.diff(soft[20].astype(float))).max() < 60
    k = effects.motion_blur_kernel(np.array([8.0, 0.0]))
    moved = effects.apply_effects(img, np.random.default_rng(0), 1.0, None, 0.0, k, 0.0)
    assert np.abs(np.diff(moved[20].astype(float))).max() < 40
    vertical = effects.motion_blur_kernel(np.array([0.0, 8.0]))
    along = effects.apply_effects(img, np.random.default_rng(0), 1.0, None, 0.0, vertical, 0.0)
    assert np.abs(np.diff(along[20].astype(float))).max() == 200  # blur along the edge: none


@pytest.mark.parametrize("kind", SCENES)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_scenes_keep_furniture_out_of_the_free_box(kind, seed):
    s = build_scene(kind, np.random.default_rng(seed), 10)
    assert np.all(s.room_lo < s.free_lo) or kind == "corridor"
    assert np.all(s.free_lo < s.free_hi) and np.all(s.free_hi < s.room_hi)
    for lo, hi in s.boxes:
        assert np.all(lo >= s.room_lo - 1e-9) and np.all(hi <= s.room_hi + 1e-9)
        overlap = np.all(lo < s.free_hi + 0.3) and np.all(hi > s.free_lo - 0.3)
        assert not overlap, (lo, hi)
    for f in s.faces:
        assert f.hi[0] > f.lo[0] and f.hi[1] > f.lo[1]
        assert 0 <= f.texture < 10 and f.tile_m > 0 and f.side in (-1, 1)
    assert len(s.lights) >= 1 and np.all(s.light_power > 0)
    assert np.all(s.lights[:, 2] < s.room_hi[2])
