"""avio: monocular visual-inertial odometry with learned front ends and online continual learning.

Data flows one way: ``avio.data`` → front end (``avio.learning``) → back end (``avio.backend``,
``avio.factors``) → feedback losses (``avio.learning``); ``avio.vio`` orchestrates.
"""

__version__ = "0.1.0"
