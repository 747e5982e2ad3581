"""torch SE3 equals gtsam.Pose3 (Expmap, Logmap, retract, localCoordinates, ExpmapDerivative)."""

from __future__ import annotations

import gtsam
import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from avio.geometry import se3

vec6 = st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6).map(np.array)
tiny6 = st.lists(st.floats(-1e-5, 1e-5), min_size=6, max_size=6).map(np.array)


@settings(max_examples=60, deadline=None)
@given(st.one_of(vec6, tiny6))
def test_expmap_logmap_and_derivative_match_gtsam(xi: np.ndarray) -> None:
    R, t = se3.expmap(torch.tensor(xi))
    P = gtsam.Pose3.Expmap(xi)
    np.testing.assert_allclose(R.numpy(), P.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(t.numpy(), P.translation(), atol=1e-12)
    np.testing.assert_allclose(se3.logmap(R, t).numpy(), gtsam.Pose3.Logmap(P), atol=1e-10)
    np.testing.assert_allclose(se3.expmap_derivative(torch.tensor(xi)).numpy(),
                               gtsam.Pose3.ExpmapDerivative(xi), atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(vec6, vec6)
def test_retract_and_local_coordinates_match_gtsam(a: np.ndarray, xi: np.ndarray) -> None:
    T = gtsam.Pose3.Expmap(a)
    R, t = se3.pose_from_gtsam(T)
    R2, t2 = se3.retract(torch.tensor(R), torch.tensor(t), torch.tensor(xi))
    T2 = T.retract(xi)
    np.testing.assert_allclose(R2.numpy(), T2.rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(t2.numpy(), T2.translation(), atol=1e-12)
    loc = se3.local_coordinates(torch.tensor(R), torch.tensor(t), R2, t2)
    np.testing.assert_allclose(loc.numpy(), T.localCoordinates(T2), atol=1e-9)


def test_wheel_retract_is_expmap_not_cayley() -> None:
    T = gtsam.Pose3(gtsam.Rot3.Rodrigues(0.1, 0.2, 0.3), np.array([1.0, 2.0, 3.0]))
    xi = np.array([0.8, -0.5, 0.6, 1.0, 2.0, -0.5])
    np.testing.assert_allclose(T.retract(xi).matrix(),
                               T.compose(gtsam.Pose3.Expmap(xi)).matrix(), atol=1e-14)


def test_expmap_derivative_is_right_jacobian_by_differences() -> None:
    xi = torch.tensor([0.4, -0.3, 0.2, 0.5, -1.0, 0.7], dtype=torch.float64)
    J = se3.expmap_derivative(xi)
    R0, t0 = se3.expmap(xi)
    for k in range(6):
        d = torch.zeros(6, dtype=torch.float64)
        d[k] = 1e-6
        R1, t1 = se3.expmap(xi + d)
        fd = se3.local_coordinates(R0, t0, R1, t1) / 1e-6
        np.testing.assert_allclose(fd.numpy(), J[:, k].numpy(), atol=1e-5)


def test_gtsam_helpers_round_trip_and_matrix() -> None:
    rng = np.random.default_rng(3)
    xi = rng.normal(size=6)
    P = gtsam.Pose3.Expmap(xi)
    R, t = se3.pose_from_gtsam(P)
    assert se3.pose_to_gtsam(R, t).equals(P, 1e-12)
    M = se3.to_matrix(torch.tensor(R), torch.tensor(t)).numpy()
    np.testing.assert_allclose(M, P.matrix(), atol=1e-14)
    assert se3.matrix_to_gtsam(M).equals(P, 1e-12)
    Ri, ti = se3.inverse(torch.tensor(R), torch.tensor(t))
    np.testing.assert_allclose(se3.to_matrix(Ri, ti).numpy(), P.inverse().matrix(), atol=1e-12)


def test_expmap_gradients_finite_at_zero() -> None:
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: torch.cat([se3.expmap(x)[0].flatten(),
                                                         se3.expmap(x)[1]]), (xi,))
