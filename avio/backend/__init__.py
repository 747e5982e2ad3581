"""Back end: the sliding window and its two solvers (GTSAM at run time, torch for gradients).

``window`` (the data structure both read), ``gtsam_window`` (factor graph + damped GN on GTSAM's
linear solver), ``torch_ba`` (the differentiable replica: ``visual_gauss_newton`` and
``window_gauss_newton``), ``marginalization`` (oldest keyframe -> Gaussian prior), ``compare``
(agreement and timing), ``synthetic_windows`` (test and benchmark windows).
"""
