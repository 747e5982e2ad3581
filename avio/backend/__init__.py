"""Back end: the sliding window and its two solvers (GTSAM at run time, torch for gradients).

``window`` (the data structure both read), ``problem`` (solve settings), ``gtsam_window`` (factor
graph + damped GN on GTSAM's linear solver, with ``visual_schur`` eliminating the inverse depths),
``torch_ba`` (the differentiable replica: ``visual_gauss_newton`` and ``window_gauss_newton``,
over ``visual_terms``, ``imu_jacobians`` and ``schur``), ``marginalization`` (oldest keyframe ->
Gaussian prior). Comparing and timing the two solvers is evaluation: ``avio.eval``.
"""
