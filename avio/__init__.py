"""avio: monocular visual-inertial odometry with learned front ends and online continual learning.

Layers, from the ground up (docs/architecture.md; import-linter contracts in pyproject.toml):
``errors``/``io_utils``/``timing``, ``config_io``, ``geometry``, ``data``, ``imu``, ``factors``,
``backend``, ``learning``, ``frontend``, ``vio``, ``eval``, ``cli``, ``commands``. A module imports
only from its own layer or below.
"""

__version__ = "0.1.0"
