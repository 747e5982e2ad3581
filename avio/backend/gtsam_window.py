"""GTSAM sliding-window bundle adjustment: build the factor graph of a Window and run GN steps.

Keys X(k), V(k), B(k) per keyframe and D(p) per patch (``avio.factors.keys``). Factors: one
reprojection CustomFactor per patch over the C++ kernel (``avio.factors.reprojection``), an
ImuFactor per interval preintegrated at the predicted bias plus the learned-bias prior
(``learned`` mode) or CombinedImuFactor (``random_walk``), the marginalisation prior as a
LinearContainerFactor, or else priors on the first keyframe.

The Gauss-Newton loop is ours, on GTSAM's linearised ``GaussianFactorGraph`` and GTSAM's own
linear solver (multifrontal elimination): each iteration linearises the graph, adds the fixed
damping as isotropic zero-mean JacobianFactors sqrt(lambda) I on every variable (the same
additive lambda the torch replica adds; DPVO damps likewise), solves, and retracts. In visual
mode the poses of the frames held fixed are constants of the factors, not variables.

Fast path (default, ``gauss_newton(schur=True)``): linearising ~1,000 Python CustomFactors and
eliminating ~1,000 depth variables one by one costs ~50 ms per iteration on a full window, so
the visual terms are instead assembled from one batched kernel call and their inverse depths
eliminated in numpy (``VisualSchur``: the Schur complement that GTSAM's elimination with the
depths ordered first computes); GTSAM linearises the IMU factors and priors and solves the
pose/velocity/bias system with the reduced visual terms added as HessianFactors. The full
graph of CustomFactors stays the reference (``schur=False``), built on first use.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass

import gtsam
import numpy as np

from avio.backend.problem import (
    SolveConfig,
    bias_chain_sigmas,
    check_window_for,
    first_pose_information,
)
from avio.backend.visual_schur import VisualSchur
from avio.backend.window import STATE_DIM, MarginalPrior, Window
from avio.data.types import ImuNoise
from avio.errors import SolverError
from avio.factors.bias_prior import bias_prior_factor
from avio.factors.imu import imu_factor, integrate_measurements
from avio.factors.keys import B, D, V, X
from avio.factors.reprojection import (
    ReprojectionCache,
    VisualProblem,
    reprojection_factors,
    reprojection_terms,
)
from avio.geometry.se3 import pose_from_gtsam, pose_to_gtsam
from avio.imu.params import combined_preintegration_params, preintegration_params


class GtsamGraph:
    """A built window problem: the factor graph, its values, the reprojection cache, the dims.

    The non-visual factors (IMU, bias priors, marginalisation or first-keyframe priors) are
    built at once in ``other``; the per-patch reprojection CustomFactors, their cache and the
    full Values (with the inverse depths) only when first asked for (``graph``, ``cache``,
    ``values``): the solver's fast path reads the visual terms from the batched kernel
    directly (``VisualSchur``) and never calls them.
    """

    def __init__(self, window: Window, fixed: frozenset[int], with_imu: bool,
                 other: gtsam.NonlinearFactorGraph, states: gtsam.Values,
                 dims: dict[int, int]) -> None:
        self.window = window
        self.fixed = fixed
        self.with_imu = with_imu
        self.other = other
        self.states = states  # keyframe states only (no inverse depths)
        self.dims = dims
        self.problem = visual_problem(window)
        # Damping factors per (damping, with the depths): built once, reused every iteration.
        self._damping: dict[tuple[float, bool], gtsam.GaussianFactorGraph] = {}
        self._graph: gtsam.NonlinearFactorGraph | None = None
        self._cache: ReprojectionCache | None = None
        self._values: gtsam.Values | None = None
        self._schur: VisualSchur | None = None

    @property
    def cache(self) -> ReprojectionCache:
        """The per-patch reprojection cache of the CustomFactors."""
        if self._cache is None:
            w = self.window
            self._cache = ReprojectionCache(self.problem, w.n_frames,
                                            {k: (w.R_wb[k], w.t_wb[k]) for k in self.fixed})
        return self._cache

    @property
    def graph(self) -> gtsam.NonlinearFactorGraph:
        """The full factor graph: one reprojection CustomFactor per patch, then ``other``."""
        if self._graph is None:
            graph = gtsam.NonlinearFactorGraph()
            for f in reprojection_factors(self.cache):
                graph.add(f)
            graph.push_back(self.other)
            self._graph = graph
        return self._graph

    @property
    def values(self) -> gtsam.Values:
        """Initial values of every variable (keyframe states and inverse depths)."""
        if self._values is None:
            self._values = with_depths(self.states, self.window.inv_depth)
        return self._values

    @property
    def schur(self) -> VisualSchur:
        """The batched visual normal equations with the depths eliminated (fast path)."""
        if self._schur is None:
            self._schur = VisualSchur(self.problem, self.window.n_frames, self.fixed)
        return self._schur


def with_depths(states: gtsam.Values, inv_depth: np.ndarray) -> gtsam.Values:
    """A copy of ``states`` with the inverse depths D(p) inserted."""
    values = gtsam.Values(states)
    for p, d in enumerate(np.asarray(inv_depth, dtype=np.float64).tolist()):
        values.insert(D(p), np.array([d]))
    return values


def visual_problem(window: Window) -> VisualProblem:
    """The static visual data of a window, as the C++ kernel reads it."""
    return VisualProblem(window.patch_uv, window.patch_frame, window.edge_patch, window.edge_dst,
                         window.target_uv, window.weight, window.intrinsics, window.T_bc,
                         window.image_size)


def make_pim(window: Window, k: int, combined: bool = False):  # noqa: ANN201 - gtsam pim
    """GTSAM preintegration of interval k -> k+1 at the predicted bias of keyframe k (its valid,
    unpadded samples through ``avio.factors.imu.integrate_measurements``); a new object."""
    return _integrate_interval(combined, window.imu.noise, *_interval_inputs(window, k))


def _interval_inputs(window: Window, k: int) -> tuple[np.ndarray, ...]:
    """Interval k's predicted bias (acc, gyro) and valid samples (acc, gyro, dt)."""
    valid = np.asarray(window.imu_mask[k], dtype=bool)
    return (np.asarray(window.bias_pred_acc[k], dtype=np.float64),
            np.asarray(window.bias_pred_gyro[k], dtype=np.float64),
            *(np.ascontiguousarray(a[valid], dtype=np.float64)
              for a in (window.imu_acc[k], window.imu_gyro[k], window.imu_dt[k])))


def _integrate_interval(combined: bool, noise: ImuNoise, ba: np.ndarray, bg: np.ndarray,
                        acc: np.ndarray, gyro: np.ndarray, dt: np.ndarray):  # noqa: ANN202
    bias = gtsam.imuBias.ConstantBias(ba, bg)
    if combined:
        pim = gtsam.PreintegratedCombinedMeasurements(combined_preintegration_params(noise), bias)
    else:
        pim = gtsam.PreintegratedImuMeasurements(preintegration_params(noise), bias)
    return integrate_measurements(pim, acc, gyro, dt)


# Preintegrations by content, for the factors only (a factor copies its preintegration, so they
# can share one): an interval keeps its samples and predicted bias over the ~10 solves it
# stays in the window, and re-integrating it every time cost ~1 % of a run.
_PIM_CACHE: OrderedDict[tuple, object] = OrderedDict()
_PIM_CACHE_SIZE = 64


def _factor_pim(window: Window, k: int, combined: bool = False):  # noqa: ANN202 - gtsam pim
    """``make_pim``'s result, shared between equal intervals: pass it to a factor only."""
    inputs = _interval_inputs(window, k)
    key = (combined, window.imu.noise, *(a.tobytes() for a in inputs))
    pim = _PIM_CACHE.get(key)
    if pim is None:
        pim = _PIM_CACHE[key] = _integrate_interval(combined, window.imu.noise, *inputs)
        if len(_PIM_CACHE) > _PIM_CACHE_SIZE:
            _PIM_CACHE.popitem(last=False)
    else:
        _PIM_CACHE.move_to_end(key)
    return pim


def insert_states(window: Window, values: gtsam.Values, with_imu: bool,
                  fixed: frozenset[int] = frozenset(), depths: bool = True) -> None:
    """Insert the window's keyframe states (poses of ``fixed`` frames excepted) and depths."""
    for k in range(window.n_frames):
        if k not in fixed:
            values.insert(X(k), pose_to_gtsam(window.R_wb[k], window.t_wb[k]))
        if with_imu:
            values.insert(V(k), np.asarray(window.v_w[k], dtype=np.float64))
            values.insert(B(k), gtsam.imuBias.ConstantBias(window.bias_acc[k],
                                                           window.bias_gyro[k]))
    if depths:
        for p in range(window.n_patches):
            values.insert(D(p), np.array([float(window.inv_depth[p])]))


def prior_container(prior: MarginalPrior) -> gtsam.LinearContainerFactor:
    """The marginalisation prior as a LinearContainerFactor at its linearisation point.

    The residual A delta - b over all the prior's keys is one JacobianFactor. The wrapper's
    JacobianFactor constructors take up to 3 keys, but a GaussianConditional takes any list of
    (key, block) terms and is a JacobianFactor (all keys frontal, unit noise): converting it
    gives the dense factor in ~1 ms, where summing 400+ unary and pairwise HessianFactors took
    ~5 ms. The Jacobian form also keeps GTSAM's re-centring exact (b - A delta; a HessianFactor
    re-centred far from its point loses its constant term to cancellation).
    """
    terms: list[tuple[int, np.ndarray]] = []
    lin = gtsam.Values()
    for m, k in enumerate(prior.frames):
        k = int(k)
        c = m * STATE_DIM
        terms += [(X(k), prior.A[:, c:c + 6]), (V(k), prior.A[:, c + 6:c + 9]),
                  (B(k), prior.A[:, c + 9:c + 15])]
        lin.insert(X(k), pose_to_gtsam(prior.R_lin[m], prior.t_lin[m]))
        lin.insert(V(k), prior.v_lin[m].astype(np.float64))
        lin.insert(B(k), gtsam.imuBias.ConstantBias(prior.ba_lin[m], prior.bg_lin[m]))
    rows = prior.A.shape[0]
    dense = gtsam.GaussianConditional(terms, len(terms), np.asarray(prior.b, dtype=np.float64),
                                      gtsam.noiseModel.Unit.Create(rows))
    return gtsam.LinearContainerFactor(gtsam.JacobianFactor(dense), lin)


def build_graph(window: Window, config: SolveConfig) -> GtsamGraph:
    """Factor graph and initial values of a window for the chosen mode."""
    check_window_for(window, config)
    other = gtsam.NonlinearFactorGraph()
    states = gtsam.Values()
    with_imu = config.uses_imu
    K = window.n_frames
    fixed = frozenset(range(min(config.n_fixed, K))) if config.mode == "visual" else frozenset()
    insert_states(window, states, with_imu, fixed, depths=False)
    dims: dict[int, int] = {}
    for k in range(K):
        if k not in fixed:
            dims[X(k)] = 6
        if with_imu:
            dims[V(k)] = 3
            dims[B(k)] = 6
    for p in range(window.n_patches):
        dims[D(p)] = 1
    if config.mode != "visual":
        add_imu_factors(window, config, other)
        if window.prior is not None:
            other.add(prior_container(window.prior))
        else:
            add_first_priors(window, config, other)
    return GtsamGraph(window, fixed, with_imu, other, states, dims)


def add_imu_factors(window: Window, config: SolveConfig, graph: gtsam.NonlinearFactorGraph,
                     frames: list[int] | None = None) -> None:
    """IMU factors between consecutive keyframes, and the learned-bias priors (only the factors
    of the intervals starting at, and the states of, ``frames`` when given)."""
    K = window.n_frames
    frames = list(range(K)) if frames is None else [int(k) for k in frames]
    for k in (k for k in frames if k < K - 1):
        if config.mode == "learned":
            graph.add(imu_factor(X(k), V(k), X(k + 1), V(k + 1), B(k), _factor_pim(window, k)))
        else:
            pim = _factor_pim(window, k, combined=True)
            graph.add(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), B(k + 1),
                                              pim))
    if window.zero_velocity is not None:
        still = gtsam.noiseModel.Isotropic.Sigma(3, config.zero_velocity_sigma)
        for k in (int(k) for k in np.nonzero(window.zero_velocity)[0] if k in frames):
            graph.add(gtsam.PriorFactorVector(V(k), np.zeros(3), still))
    if config.bias_chain:
        sig = bias_chain_sigmas(window)
        for k in (k for k in frames if k < K - 1):
            graph.add(gtsam.BetweenFactorConstantBias(
                B(k), B(k + 1), gtsam.imuBias.ConstantBias(),
                gtsam.noiseModel.Diagonal.Sigmas(sig[k])))
    if config.mode == "learned":
        for k in frames:
            graph.add(bias_prior_factor(B(k), window.bias_pred_acc[k], window.bias_pred_gyro[k],
                                        window.imu.bias_prior_sigma_acc,
                                        window.imu.bias_prior_sigma_gyro))


def add_first_priors(window: Window, config: SolveConfig, graph: gtsam.NonlinearFactorGraph
                      ) -> None:
    """Gauge priors on keyframe 0 at its current estimate (no marginalisation prior yet)."""
    info = first_pose_information(config, window.R_wb[0])
    graph.add(gtsam.PriorFactorPose3(X(0), pose_to_gtsam(window.R_wb[0], window.t_wb[0]),
                                     gtsam.noiseModel.Gaussian.Information(info)))
    graph.add(gtsam.PriorFactorVector(V(0), np.asarray(window.v_w[0], dtype=np.float64),
                                      gtsam.noiseModel.Isotropic.Sigma(3, config.first_vel_sigma)))
    if config.mode == "random_walk":
        sig = np.array([config.first_bias_acc_sigma] * 3 + [config.first_bias_gyro_sigma] * 3)
        graph.add(gtsam.PriorFactorConstantBias(
            B(0), gtsam.imuBias.ConstantBias(window.bias_acc[0], window.bias_gyro[0]),
            gtsam.noiseModel.Diagonal.Sigmas(sig)))


def damped_linear_graph(built: GtsamGraph, values: gtsam.Values, damping: float
                        ) -> gtsam.GaussianFactorGraph:
    """Linearise at ``values`` (cache first) and add the damping factors."""
    built.cache.update(values)
    lin = built.graph.linearize(values)
    lin.push_back(damping_factors(built, damping, depths=True))
    return lin


def damping_factors(built: GtsamGraph, damping: float, depths: bool
                    ) -> gtsam.GaussianFactorGraph:
    """The damping factors of ``built`` (cached per damping value and depth flag)."""
    key = (float(damping), bool(depths))
    if key not in built._damping:
        built._damping[key] = _damping_graph(built, damping, depths)
    return built._damping[key]


def _damping_graph(built: GtsamGraph, damping: float, depths: bool = True
                   ) -> gtsam.GaussianFactorGraph:
    """Zero-mean factors sqrt(damping) I on every variable (but the depths if not ``depths``).

    Linear factors in the tangent space at the current estimate, hence the same at every
    iteration: built once per graph.
    """
    graph = gtsam.GaussianFactorGraph()
    if damping > 0:
        s = float(np.sqrt(damping))
        for key, dim in built.dims.items():
            if dim == 1 and not depths:
                continue  # the (1-dim) inverse depths are damped inside the Schur complement
            graph.push_back(gtsam.JacobianFactor(key, s * np.eye(dim), np.zeros(dim),
                                                 gtsam.noiseModel.Unit.Create(dim)))
    return graph


def gauss_newton(built: GtsamGraph, iters: int, damping: float, schur: bool = True
                 ) -> gtsam.Values:
    """``iters`` damped GN steps on GTSAM's linear solver; returns the final Values.

    ``schur`` (default): the visual terms come from one batched kernel call per iteration,
    their depths are eliminated in numpy (exactly what GTSAM's elimination with the depths
    ordered first computes) and GTSAM solves the remaining pose/velocity/bias system, with
    the IMU factors and priors linearised by GTSAM itself. ``schur=False`` is the reference:
    linearise the whole graph (per-patch CustomFactors) and let GTSAM eliminate everything.
    Both give the same step up to rounding (``tests/test_backend_speed_invariants.py``).
    """
    if not schur:
        values = built.values
        for _ in range(iters):
            lin = damped_linear_graph(built, values, damping)
            delta = _optimize(lin)
            values = values.retract(delta)
        return values
    return with_depths(*_schur_gauss_newton(built, iters, damping))


def _schur_gauss_newton(built: GtsamGraph, iters: int, damping: float
                        ) -> tuple[gtsam.Values, np.ndarray]:
    """The fast path of ``gauss_newton``: depths eliminated first, GTSAM on the rest. Returns
    the keyframe states and the inverse depths (kept in numpy: inserting ~500 depths into a
    Values and reading them back cost ~2 ms a frame)."""
    w = built.window
    schur = built.schur
    free = schur.free
    states = built.states
    d = np.asarray(w.inv_depth, dtype=np.float64).copy()
    damp = damping_factors(built, damping, depths=False)
    R = np.array(w.R_wb, dtype=np.float64)
    t = np.array(w.t_wb, dtype=np.float64)
    for _ in range(iters):
        for k in free:
            pose = states.atPose3(X(k))
            R[k] = pose.rotation().matrix()
            t[k] = pose.translation()
        red = schur.reduce(R, t, d, damping)
        lin = built.other.linearize(states)
        lin.push_back(damp)
        _push_hessian(lin, [X(k) for k in free], red.S, red.y)
        delta = _optimize(lin)
        dx = np.concatenate([delta.at(X(k)) for k in free]) if free else np.zeros(0)
        d = d + red.depth_step(dx)
        states = states.retract(delta)
    return states, d


def _push_hessian(lin: gtsam.GaussianFactorGraph, keys: list[int], S: np.ndarray,
                  y: np.ndarray) -> None:
    """Add the quadratic 0.5 x^T S x - y^T x over 6-dim ``keys`` as ONE HessianFactor.

    Built from unary + pairwise blocks (the wrapper constructs Hessians of up to 3 keys) and
    combined by ``HessianFactor(GaussianFactorGraph)``: pushed as separate blocks, GTSAM's
    elimination may meet a clique whose pairwise blocks alone are indefinite and stop with
    "indeterminate" (seen with an IMU-tight marginalisation prior in the window).
    """
    n = len(keys)
    parts = gtsam.GaussianFactorGraph()
    for i in range(n):
        si = slice(6 * i, 6 * i + 6)
        parts.push_back(gtsam.HessianFactor(keys[i], S[si, si], y[si], 0.0))
        for j in range(i + 1, n):
            sj = slice(6 * j, 6 * j + 6)
            parts.push_back(gtsam.HessianFactor(keys[i], keys[j], np.zeros((6, 6)), S[si, sj],
                                                np.zeros(6), np.zeros((6, 6)), np.zeros(6),
                                                0.0))
    if n:
        lin.push_back(gtsam.HessianFactor(parts))


def window_from_values(window: Window, values: gtsam.Values, with_imu: bool,
                       inv_depth: np.ndarray | None = None) -> Window:
    """A copy of ``window`` with the states read back from ``values`` (the inverse depths from
    ``inv_depth`` when given, else from the D keys of ``values``)."""
    K, P = window.n_frames, window.n_patches
    R = np.empty((K, 3, 3))
    t = np.empty((K, 3))
    for k in range(K):
        if values.exists(X(k)):
            R[k], t[k] = pose_from_gtsam(values.atPose3(X(k)))
        else:  # a frame held fixed in visual mode
            R[k], t[k] = window.R_wb[k], window.t_wb[k]
    v, ba, bg = window.v_w.copy(), window.bias_acc.copy(), window.bias_gyro.copy()
    if with_imu:
        for k in range(K):
            v[k] = values.atVector(V(k))
            b = values.atConstantBias(B(k))
            ba[k], bg[k] = b.accelerometer(), b.gyroscope()
    d = (np.array([values.atVector(D(p))[0] for p in range(P)]) if inv_depth is None
         else np.asarray(inv_depth, dtype=np.float64))
    return window.with_states(R, t, v, ba, bg, d)


def graph_cost(built: GtsamGraph, values: gtsam.Values, reference: bool = False) -> float:
    """Total factor-graph error 0.5 sum |whitened error|^2 at ``values`` (no damping).

    The reprojection part is 0.5 sum w r^2 from one batched kernel call (what the CustomFactors
    return); ``reference`` evaluates the full graph of CustomFactors instead.
    """
    if reference:
        built.cache.update(values)
        return float(built.graph.error(values))
    w = built.window
    R = np.array(w.R_wb, dtype=np.float64)
    t = np.array(w.t_wb, dtype=np.float64)
    for k in range(w.n_frames):
        if k not in built.fixed:
            pose = values.atPose3(X(k))
            R[k], t[k] = pose.rotation().matrix(), pose.translation()
    d = np.fromiter((values.atVector(D(p))[0] for p in range(w.n_patches)), float,
                    w.n_patches)
    res, _, _, _, valid = reprojection_terms(built.problem, R, t, d)
    visual = 0.5 * float((built.problem.weight * valid[:, None] * res * res).sum())
    return visual + float(built.other.error(values))


@dataclass
class GtsamStepResult:
    """Solution window, final cost and the time of build + linearise + solve (ms); ``values``
    (every variable, inverse depths included) is assembled on first use."""

    window: Window
    cost: float
    ms: float
    states: gtsam.Values  # the solved keyframe states (and the depths on the reference path)
    _values: gtsam.Values | None = None

    @property
    def values(self) -> gtsam.Values:
        if self._values is None:
            self._values = with_depths(self.states, self.window.inv_depth)
        return self._values


def solve_window(window: Window, config: SolveConfig, with_cost: bool = True,
                 schur: bool = True) -> GtsamStepResult:
    """One tracking step: build the graph, run ``config.iters`` GN iterations, read states.

    ``schur`` picks ``gauss_newton``'s fast path (default) or the all-GTSAM reference.
    """
    t0 = time.perf_counter()
    built = build_graph(window, config)
    if schur:
        states, d = _schur_gauss_newton(built, config.iters, config.damping)
        ms = (time.perf_counter() - t0) * 1e3
        res = GtsamStepResult(window_from_values(window, states, config.uses_imu, d),
                              float("nan"), ms, states)
    else:
        values = gauss_newton(built, config.iters, config.damping, schur=False)
        ms = (time.perf_counter() - t0) * 1e3
        res = GtsamStepResult(window_from_values(window, values, config.uses_imu),
                              float("nan"), ms, values, values)
    if with_cost:
        res.cost = graph_cost(built, res.values)
    return res


def _optimize(lin: gtsam.GaussianFactorGraph) -> gtsam.VectorValues:
    """GTSAM's linear solve, with its indeterminate-system failure as a clear SolverError."""
    try:
        return lin.optimize()
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise SolverError(
            "GTSAM found the window's linear system indeterminate (" + " ".join(first[:3])
            + "); more damping or more fixed frames (visual mode) make it solvable"
        ) from None
