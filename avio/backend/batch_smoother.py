"""Batch smoothing: every keyframe of a pass solved at once (Levenberg-Marquardt on GTSAM).

The sliding window sees 10 keyframes and forgets the rest into a linearised prior; a smoother
that holds all of them with every reprojection, IMU and bias factor the window ever had
knows more than any window did. This solves such a ``Window`` (as many keyframes as the pass
had) on the window's own factor graph (``gtsam_window.build_graph``: per-patch reprojection
CustomFactors, IMU and bias factors, gauge priors on the first keyframe) with GTSAM's sparse
linear solver, damped Gauss-Newton steps accepted only when the graph's cost falls
(Levenberg-Marquardt with the window's additive damping). ``avio.learning.teacher`` builds the
window from a recorded pass and turns the solution into learning targets.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from avio.backend.gtsam_window import (
    _optimize,
    build_graph,
    damped_linear_graph,
    graph_cost,
    window_from_values,
)
from avio.backend.problem import SolveConfig
from avio.backend.window import Window
from avio.errors import ConfigError, SolverError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SmootherConfig:
    """Levenberg-Marquardt on the whole pass: at most ``iters`` accepted-or-refused steps,
    additive damping starting at ``damping`` (x ``up`` on a refused step, / ``down`` on an
    accepted one, never below ``min_damping``), stopping when the cost falls by less than
    ``rel_tol`` of itself."""

    iters: int = 15
    damping: float = 1e-3
    min_damping: float = 1e-6
    up: float = 10.0
    down: float = 3.0
    rel_tol: float = 1e-6

    def __post_init__(self) -> None:
        if self.iters < 1 or not (self.damping > 0 and self.min_damping > 0):
            raise ConfigError("smoother iters must be >= 1 and its damping > 0")
        if not (self.up > 1 and self.down > 1 and self.rel_tol >= 0):
            raise ConfigError("smoother up and down must be > 1, rel_tol >= 0")


@dataclass
class SmoothResult:
    """The smoothed window, its cost before and after, and the steps taken / accepted."""

    window: Window
    cost_before: float
    cost_after: float
    steps: int
    accepted: int


def smooth_batch(window: Window, solve: SolveConfig, config: SmootherConfig | None = None
                 ) -> SmoothResult:
    """Levenberg-Marquardt on all of ``window`` in ``solve``'s mode (its iteration count and
    damping are not used: ``config``'s are). Raises SolverError when no step can be taken."""
    cfg = config or SmootherConfig()
    built = build_graph(window, dataclasses.replace(solve, iters=0))
    values = built.values
    cost = cost0 = graph_cost(built, values)
    if not np.isfinite(cost):
        raise SolverError("the batch problem's cost is not finite at its initial estimate")
    lam, steps, accepted = cfg.damping, 0, 0
    for _ in range(cfg.iters):
        steps += 1
        try:
            delta = _optimize(damped_linear_graph(built, values, lam))
        except SolverError:
            lam *= cfg.up
            continue
        trial = values.retract(delta)
        new = graph_cost(built, trial)
        if np.isfinite(new) and new < cost:
            done = cost - new < cfg.rel_tol * cost
            values, cost = trial, new
            accepted += 1
            lam = max(lam / cfg.down, cfg.min_damping)
            if done:
                break
        else:
            lam *= cfg.up
    log.info("batch smoother: %d keyframes, %d patches, cost %.4g -> %.4g (%d of %d steps)",
             window.n_frames, window.n_patches, cost0, cost, accepted, steps)
    return SmoothResult(window_from_values(window, values, solve.uses_imu), cost0, cost, steps,
                        accepted)
