"""Evaluation: TUM trajectory files, evo-based ATE/RPE with SE(3)/Sim(3) alignment, plots.

Also everything else that measures: ``odometry`` (a run against its ground truth),
``epipolar``, ``frontend`` (end-point error of the front ends), ``imu_bias`` (bias models on real
IMU), ``solver_compare`` (GTSAM window vs torch replica), ``profiling``, ``benchmark``, and
``synthetic_windows``, the synthetic solver windows they and the tests use.
"""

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
