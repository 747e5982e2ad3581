"""Exceptions that name the offending file and the problem, so users never see a deep traceback."""

from __future__ import annotations

from pathlib import Path


class AvioError(Exception):
    """Base class of every error avio raises on purpose."""


class DataError(AvioError):
    """Bad input data: ``path`` is the file (or folder) at fault, ``problem`` says what is wrong."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class CalibrationError(DataError):
    """Missing or malformed camera / IMU calibration."""


class ImageError(DataError):
    """Missing, unreadable or corrupt image."""


class TimestampError(DataError):
    """Timestamps that do not increase, or frames and IMU that do not overlap."""


class ImuGapError(DataError):
    """An IMU gap longer than the allowed bound, or no IMU over a frame interval."""


class GroundTruthError(DataError):
    """Missing or malformed ground truth."""


class WeightsError(DataError):
    """Missing or incompatible network weights."""


class EvaluationError(AvioError):
    """Trajectories that cannot be evaluated (no overlap in time, too few poses)."""


class SolverError(AvioError):
    """A window the solver cannot solve (e.g. GTSAM finds the linear system indeterminate)."""


class ConfigError(AvioError):
    """Invalid configuration or command-line combination."""


class ArgumentError(AvioError, ValueError):
    """A function called with arguments that do not fit together (shapes, ranges, order): the
    calling code's mistake rather than bad user data. A ValueError too, as Python callers
    expect of a bad argument."""


class SamplingError(AvioError):
    """Too few usable samples in one example (patch centres, edges): a trainer draws another."""


def require(ok: bool, problem: str) -> None:
    """Raise ConfigError(problem) unless ``ok`` (NaN comparisons are False, so NaN fails): the
    one-line check of a config dataclass's ``__post_init__``."""
    if not ok:
        raise ConfigError(problem)
