"""Visual-only torch Gauss-Newton: exact Jacobians, convergence, gauge, gradients, robustness."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avio.backend.torch_ba import visual_cost, visual_gauss_newton
from avio.backend.visual_terms import linearize_edges
from avio.eval.synthetic_windows import (
    PRESETS,
    WindowPreset,
    ground_truth_of,
    make_synthetic_window,
)
from avio.geometry import se3
from avio.geometry.projection import reproject

SMALL = WindowPreset(4, 5, 3)


def _args(w, dtype=torch.float64):
    f = lambda a: torch.as_tensor(a, dtype=dtype)  # noqa: E731
    i = lambda a: torch.as_tensor(a, dtype=torch.long)  # noqa: E731
    return dict(R_wb=f(w.R_wb), t_wb=f(w.t_wb), inv_depth=f(w.inv_depth),
                patch_uv=f(w.patch_uv), patch_frame=i(w.patch_frame),
                edge_patch=i(w.edge_patch), edge_dst=i(w.edge_dst),
                target_uv=f(w.target_uv), weight=f(w.weight),
                intrinsics=f(w.intrinsics), T_bc=f(w.T_bc))


def _noise_free(seed: int, preset) -> dict:
    """A window whose targets are the exact projections of the true scene, frames 0-1 at GT."""
    w = make_synthetic_window(seed, preset, pixel_noise=0.0, outlier_frac=0.0)
    R_gt, t_gt = ground_truth_of(seed, preset)
    a = _args(w)
    inv_gt = torch.as_tensor(make_synthetic_window(seed, preset, depth_noise=0.0).inv_depth)
    src = a["patch_frame"][a["edge_patch"]]
    uv, _ = reproject(torch.as_tensor(R_gt), torch.as_tensor(t_gt), a["T_bc"], a["intrinsics"],
                      a["patch_uv"][a["edge_patch"]], inv_gt[a["edge_patch"]], src, a["edge_dst"])
    a["target_uv"] = uv
    a["R_wb"][:2] = torch.as_tensor(R_gt[:2])
    a["t_wb"][:2] = torch.as_tensor(t_gt[:2])
    return a, R_gt, t_gt, inv_gt


def test_analytic_jacobians_equal_autograd() -> None:
    a = _args(make_synthetic_window(2, SMALL))
    F, P = a["R_wb"].shape[0], a["inv_depth"].shape[0]

    def pred(xi: torch.Tensor, dd: torch.Tensor) -> torch.Tensor:
        R, t = se3.retract(a["R_wb"], a["t_wb"], xi.view(F, 6))
        d = a["inv_depth"] + dd
        ep = a["edge_patch"]
        return reproject(R, t, a["T_bc"], a["intrinsics"], a["patch_uv"][ep], d[ep],
                         a["patch_frame"][ep], a["edge_dst"])[0]

    Jx, Jd = torch.autograd.functional.jacobian(
        pred, (torch.zeros(F * 6, dtype=torch.float64), torch.zeros(P, dtype=torch.float64)))
    Jx = Jx.view(-1, 2, F, 6)
    lin = linearize_edges(**{k: a[k] for k in a if k != "weight"})
    e = torch.arange(a["edge_patch"].shape[0])
    src = a["patch_frame"][a["edge_patch"]]
    assert lin.valid.all()
    torch.testing.assert_close(lin.J_src, Jx[e, :, src], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(lin.J_dst, Jx[e, :, a["edge_dst"]], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(lin.J_depth, Jd[e, :, a["edge_patch"]], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(lin.residual, a["target_uv"] - pred(
        torch.zeros(F * 6, dtype=torch.float64), torch.zeros(P, dtype=torch.float64)))


def test_noise_free_window_converges_to_ground_truth() -> None:
    a, R_gt, t_gt, inv_gt = _noise_free(5, "cpu")
    c0 = float(visual_cost(**a))
    R, t, d = visual_gauss_newton(**a, n_fixed=2, iters=6, damping=1e-6)
    c = float(visual_cost(R, t, d, **{k: v for k, v in a.items()
                                      if k not in ("R_wb", "t_wb", "inv_depth")}))
    assert c < 1e-10 * c0
    np.testing.assert_allclose(t.numpy(), t_gt, atol=1e-6)
    np.testing.assert_allclose(R.numpy(), R_gt, atol=1e-7)
    np.testing.assert_allclose(d.numpy(), inv_gt.numpy(), rtol=1e-6)


def test_two_iterations_reduce_cost_and_keep_fixed_frames() -> None:
    a = _args(make_synthetic_window(3, "cpu"))
    c0 = float(visual_cost(**a))
    R, t, d = visual_gauss_newton(**a, n_fixed=1, iters=2)
    rest = {k: v for k, v in a.items() if k not in ("R_wb", "t_wb", "inv_depth")}
    c2 = float(visual_cost(R, t, d, **rest))
    assert c2 < 0.2 * c0
    assert torch.equal(R[0], a["R_wb"][0]) and torch.equal(t[0], a["t_wb"][0])
    assert not torch.allclose(t[1], a["t_wb"][1])


def test_gradcheck_wrt_targets_and_weights() -> None:
    a = _args(make_synthetic_window(4, WindowPreset(4, 3, 2)))
    target, weight = a.pop("target_uv"), a.pop("weight")

    def f(tu: torch.Tensor, wt: torch.Tensor) -> torch.Tensor:
        R, t, d = visual_gauss_newton(**a, target_uv=tu, weight=wt, n_fixed=2, iters=2)
        return torch.cat([R.flatten(), t.flatten(), d])

    assert torch.autograd.gradcheck(
        f, (target.clone().requires_grad_(), weight.clone().requires_grad_()),
        eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_masked_edges_have_no_effect() -> None:
    w = make_synthetic_window(6, SMALL)
    a = _args(w)
    base = visual_gauss_newton(**a)
    # Push one patch far behind every target: its edges are masked, its depth only damped.
    a2 = _args(w)
    k = 0
    a2["inv_depth"][k] = -1.0
    out = visual_gauss_newton(**a2)
    lin = linearize_edges(**{kk: a2[kk] for kk in a2 if kk != "weight"})
    assert not lin.valid[a2["edge_patch"] == k].any()
    assert lin.valid[a2["edge_patch"] != k].all()
    # Changing the masked edges' targets does not change anything.
    a3 = _args(w)
    a3["inv_depth"][k] = -1.0
    a3["target_uv"][a3["edge_patch"] == k] += 50.0
    out3 = visual_gauss_newton(**a3)
    for x, y in zip(out, out3, strict=True):
        torch.testing.assert_close(x, y, atol=0, rtol=0)
    # The masked patch's depth only feels the damping: it does not move.
    assert out[2][k] == a2["inv_depth"][k]
    assert torch.isfinite(out[1]).all() and not torch.equal(out[1], base[1])


def test_degenerate_systems_stay_finite_float32() -> None:
    a = _args(make_synthetic_window(7, SMALL), dtype=torch.float32)
    a["weight"] = torch.zeros_like(a["weight"], requires_grad=True)  # no information at all
    R, t, d = visual_gauss_newton(**a, n_fixed=0)
    assert torch.isfinite(R).all() and torch.isfinite(t).all() and torch.isfinite(d).all()
    (R.sum() + t.sum() + d.sum()).backward()
    assert torch.isfinite(a["weight"].grad).all()
    b = _args(make_synthetic_window(7, PRESETS["cpu"]), dtype=torch.float32)
    b["weight"] = b["weight"] * 1e4  # badly scaled, monocular scale free (one fixed frame)
    R, t, d = visual_gauss_newton(**b, n_fixed=1, damping=1e-4)
    assert torch.isfinite(t).all() and torch.isfinite(d).all()


def test_float32_close_to_float64() -> None:
    w = make_synthetic_window(8, "cpu")
    # Two fixed frames fix the monocular scale, the direction float32 round-off would move.
    o64 = visual_gauss_newton(**_args(w), n_fixed=2)
    o32 = visual_gauss_newton(**_args(w, torch.float32), n_fixed=2)
    assert o32[1].dtype == torch.float32
    np.testing.assert_allclose(o32[1].numpy(), o64[1].numpy(), atol=1e-4)
    np.testing.assert_allclose(o32[2].numpy(), o64[2].numpy(), atol=1e-4)


def test_bad_inputs_raise() -> None:
    a = _args(make_synthetic_window(9, SMALL))
    bad = dict(a, edge_dst=a["edge_dst"] + 100)
    with pytest.raises(ValueError, match="edge_dst"):
        visual_gauss_newton(**bad)
    bad = dict(a, weight=a["weight"][:-1])
    with pytest.raises(ValueError, match="weight"):
        visual_gauss_newton(**bad)
    with pytest.raises(ValueError, match="damping"):
        visual_gauss_newton(**a, damping=-1.0)
