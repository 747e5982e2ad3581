"""Evaluation: TUM trajectory files, evo-based ATE/RPE with SE(3)/Sim(3) alignment, plots."""

from avio.eval.metrics import EvaluationError, ate, rpe
from avio.eval.plot import plot_trajectory
from avio.eval.trajectory import Trajectory, read_tum, write_tum

__all__ = [
    "EvaluationError",
    "Trajectory",
    "ate",
    "plot_trajectory",
    "read_tum",
    "rpe",
    "write_tum",
]
