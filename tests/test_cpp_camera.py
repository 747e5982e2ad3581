"""The pinhole kernel bound from C++ agrees with numpy and with finite differences."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from avio import _cpp

K = np.array([458.654, 457.296, 367.215, 248.375])


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-3, 3), st.floats(-3, 3), st.floats(0.2, 30.0),
)
def test_project_matches_formula_and_fd(x: float, y: float, z: float) -> None:
    p = np.array([[x, y, z]])
    uv, J, valid = _cpp.project(p, K)
    assert valid[0]
    np.testing.assert_allclose(uv[0], [K[0] * x / z + K[2], K[1] * y / z + K[3]], rtol=1e-12)
    h = 1e-6
    for k in range(3):
        dp = np.zeros((1, 3))
        dp[0, k] = h
        fd = (_cpp.project(p + dp, K)[0] - _cpp.project(p - dp, K)[0])[0] / (2 * h)
        np.testing.assert_allclose(J[0, :, k], fd, atol=1e-5 * (1 + np.abs(fd).max()))


def test_project_masks_points_behind_camera() -> None:
    uv, J, valid = _cpp.project(np.array([[0.0, 0.0, -1.0], [0.1, 0.0, 1.0]]), K)
    assert valid.tolist() == [False, True]
    assert np.isnan(uv[0]).all() and not np.isnan(uv[1]).any()
