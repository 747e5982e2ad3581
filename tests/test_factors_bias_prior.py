"""Learned-bias-prior factor: C++ kernel, GTSAM CustomFactor, Jacobians and a tiny solve."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio import _cpp
from avio.errors import ConfigError
from avio.factors.bias_prior import bias_prior_factor, bias_prior_whitened

KEY = gtsam.symbol("b", 3)
floats = st.floats(-0.5, 0.5, allow_nan=False)


@settings(max_examples=30, deadline=None)
@given(st.lists(floats, min_size=12, max_size=12), st.floats(1e-3, 0.3), st.floats(1e-4, 0.03))
def test_factor_error_and_jacobian(vals: list[float], s_a: float, s_g: float) -> None:
    b_vec, b_hat = np.array(vals[:6]), np.array(vals[6:])
    f = bias_prior_factor(KEY, b_hat[:3], b_hat[3:], s_a, s_g)
    values = gtsam.Values()
    values.insert(KEY, gtsam.imuBias.ConstantBias(b_vec[:3], b_vec[3:]))
    sig = np.array([s_a] * 3 + [s_g] * 3)
    np.testing.assert_allclose(f.unwhitenedError(values), b_vec - b_hat, atol=1e-15)
    np.testing.assert_allclose(f.whitenedError(values), (b_vec - b_hat) / sig, rtol=1e-12)
    assert f.error(values) == pytest.approx(0.5 * np.sum(((b_vec - b_hat) / sig) ** 2), rel=1e-12)
    # Linearisation's whitened Jacobian against central differences through retract.
    A, rhs = f.linearize(values).jacobian()
    h = 1e-7
    fd = np.zeros((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        vp, vm = gtsam.Values(), gtsam.Values()
        vp.insert(KEY, values.atConstantBias(KEY).retract(d))
        vm.insert(KEY, values.atConstantBias(KEY).retract(-d))
        fd[:, k] = (f.whitenedError(vp) - f.whitenedError(vm)) / (2 * h)
    np.testing.assert_allclose(A, fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(rhs, -(b_vec - b_hat) / sig, rtol=1e-12)


def test_kernel_batched_and_whitened() -> None:
    rng = np.random.default_rng(0)
    b, b_hat = rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
    s = np.array([0.1, 0.2, 0.3, 0.01, 0.02, 0.03])
    r, J = _cpp.bias_prior(b, b_hat, s)
    np.testing.assert_allclose(r, (b - b_hat) / s, rtol=1e-14)
    np.testing.assert_allclose(J, np.broadcast_to(np.diag(1 / s), (5, 6, 6)), rtol=1e-14)
    r_raw, J_raw = _cpp.bias_prior(b, b_hat, s, whiten=False)
    np.testing.assert_allclose(r_raw, b - b_hat, atol=1e-15)
    np.testing.assert_array_equal(J_raw, np.broadcast_to(np.eye(6), (5, 6, 6)))
    torch.testing.assert_close(
        bias_prior_whitened(*(torch.tensor(x) for x in (b[:, :3], b[:, 3:], b_hat[:, :3],
                                                       b_hat[:, 3:])), s[:3], s[3:]),
        torch.tensor(r))
    with pytest.raises(ValueError, match="sigmas"):
        _cpp.bias_prior(b, b_hat, np.array([0.1, 0, 0.1, 0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="rows"):
        _cpp.bias_prior(b, b_hat[:3], s)
    with pytest.raises(ConfigError, match="sigmas"):
        bias_prior_factor(KEY, np.zeros(3), np.zeros(3), -1.0, 0.1)


def test_prior_pulls_the_bias_in_a_graph() -> None:
    """Prior alone: the solve lands on b_hat; with a second prior, on the weighted mean."""
    b_hat_a, b_hat_g = np.array([0.1, -0.2, 0.05]), np.array([0.01, 0.0, -0.02])
    graph = gtsam.NonlinearFactorGraph()
    graph.add(bias_prior_factor(KEY, b_hat_a, b_hat_g, 0.1, 0.01))
    init = gtsam.Values()
    init.insert(KEY, gtsam.imuBias.ConstantBias())
    sol = gtsam.GaussNewtonOptimizer(graph, init).optimize().atConstantBias(KEY)
    np.testing.assert_allclose(sol.accelerometer(), b_hat_a, atol=1e-12)
    np.testing.assert_allclose(sol.gyroscope(), b_hat_g, atol=1e-12)
    graph.add(bias_prior_factor(KEY, np.zeros(3), np.zeros(3), 0.1, 0.01))
    sol = gtsam.GaussNewtonOptimizer(graph, init).optimize().atConstantBias(KEY)
    np.testing.assert_allclose(sol.accelerometer(), b_hat_a / 2, atol=1e-12)
