"""Noisy sensing and Kalman tracking of the surrounding vehicles.

- :mod:`~predictors.tracking.sensing`: ``SensingSettings``, ``TrueStates``,
  ``Detections`` and the pure, seeded ``sense(true_states, ego_s, rng, settings)``.
- :mod:`~predictors.tracking.kalman`: batched pure CV / CA / IMM maths.
- :mod:`~predictors.tracking.compiled`: the same maths of one scan as compiled kernels
  (numba), which the tracker runs by default.
- :mod:`~predictors.tracking.tracker`: ``TrackerSettings`` and ``Tracker.step(detections,
  t_s) -> tuple[Track, ...]``.
- :mod:`~predictors.tracking.highway_truth`: ``true_states_from_road(road, ego_vehicle)``.
- :mod:`~predictors.tracking.metrics`: ``TrackingEvaluator`` (RMSE, id switches, coverage).
"""
