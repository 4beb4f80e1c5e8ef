"""Ground truth of a highway-env road in the project's road coordinates.

highway-env's straight roads (``RoadNetwork.straight_road_network``) run along
+x with lane ``i`` centred on ``y = i * lane_width``, lane 0 leftmost and y
growing to the right. Road coordinates put d = 0 on the left road edge, so
``s = x`` and ``d = y + lane_width / 2``; highway-env lane index ``i`` is
project lane id ``i + 1``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M
from predictors.tracking.sensing import TrueStates


def road_coordinates(
    position_xy: np.ndarray, lane_width_m: float = HIGHWAY_ENV_LANE_WIDTH_M
) -> np.ndarray:
    """(..., 2) highway-env (x, y) [m] -> (..., 2) road (s, d) [m]."""
    xy = np.asarray(position_xy, dtype=float)
    return np.stack([xy[..., 0], xy[..., 1] + 0.5 * lane_width_m], axis=-1)


def true_states_from_road(
    road: Any, ego_vehicle: Any, lane_width_m: float = HIGHWAY_ENV_LANE_WIDTH_M
) -> TrueStates:
    """True states of every vehicle on ``road`` except ``ego_vehicle``.

    road: a ``highway_env.road.road.Road`` of straight lanes along +x.
    Ids are each vehicle's index in ``road.vehicles``, stable over an episode
    because highway-v0 never removes vehicles. Speeds are the components of
    highway-env's ``velocity`` (speed along the heading).
    """
    others = [(i, v) for i, v in enumerate(road.vehicles) if v is not ego_vehicle]
    if not others:
        empty = np.zeros(0)
        return TrueStates(np.zeros(0, dtype=np.int64), empty, empty, empty, empty, empty, empty)
    ids = np.array([i for i, _ in others], dtype=np.int64)
    position = np.array([v.position for _, v in others], dtype=float)
    velocity = np.array([v.velocity for _, v in others], dtype=float)
    sd = road_coordinates(position, lane_width_m)
    return TrueStates(
        ids=ids,
        s=sd[:, 0],
        d=sd[:, 1],
        s_dot=velocity[:, 0],
        d_dot=velocity[:, 1],
        length_m=np.array([float(v.LENGTH) for _, v in others]),
        width_m=np.array([float(v.WIDTH) for _, v in others]),
    )
