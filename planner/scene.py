"""Building planner inputs from plain numbers (for embedding and tests)."""

from __future__ import annotations

import numpy as np

from predictors.messages import Track


def track_from_state(
    track_id: int,
    s_m: float,
    d_m: float,
    speed_mps: float,
    lateral_speed_mps: float = 0.0,
    *,
    position_std_m: float = 0.3,
    speed_std_mps: float = 0.2,
    covariance: np.ndarray | None = None,
    length_m: float = 5.0,
    width_m: float = 2.0,
    time_s: float = 0.0,
) -> Track:
    """A Track with a one-row history from a state in road coordinates.

    covariance: (4, 4) in TRACK_STATE layout; when None a diagonal one from
    ``position_std_m`` and ``speed_std_mps`` (a good tracker's or ground truth
    with a little sensing noise).
    """
    mean = np.array([s_m, d_m, speed_mps, lateral_speed_mps], dtype=float)
    if covariance is None:
        covariance = np.diag([position_std_m**2, position_std_m**2,
                              speed_std_mps**2, speed_std_mps**2])
    history = np.concatenate([[time_s], mean])[None, :]
    return Track(track_id, mean, np.asarray(covariance, dtype=float), history,
                 length_m=length_m, width_m=width_m)
