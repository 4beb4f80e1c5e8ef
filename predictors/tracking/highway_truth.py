"""Ground truth of a highway-env road in the project's road coordinates.

highway-env's straight roads (``RoadNetwork.straight_road_network``) run along
+x with lane ``i`` centred on ``y = i * lane_width``, lane 0 leftmost and y
growing to the right. Road coordinates put d = 0 on the left road edge, so
``s = x`` and ``d = y + lane_width / 2``; highway-env lane index ``i`` is
project lane id ``i + 1``.
"""

from __future__ import annotations

import itertools
import operator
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
    ids = [i for i, v in enumerate(road.vehicles) if v is not ego_vehicle]
    if not ids:
        empty = np.zeros(0)
        return TrueStates(np.zeros(0, dtype=np.int64), empty, empty, empty, empty, empty, empty)
    others = [road.vehicles[i] for i in ids]
    n = len(others)
    position = np.array([v.position for v in others], dtype=float)
    columns = np.empty((6, n))  # s, d, s_dot, d_dot, length, width
    columns[:2] = position.T
    columns[1] += 0.5 * lane_width_m
    if all([_plain_velocity(cls) for cls in {type(v) for v in others}]):
        # The closed loop reads ~50 vehicles every step: highway-env's velocity property
        # builds two arrays per vehicle; the same products over all at once (np.cos and
        # np.sin of an array equal their scalar calls bit for bit).
        motion = np.fromiter(itertools.chain.from_iterable(map(_MOTION, others)), float,
                             4 * n).reshape(n, 4)
        np.cos(motion[:, 1], out=columns[2])
        np.sin(motion[:, 1], out=columns[3])
        columns[2:4] *= motion[:, 0]
        columns[4:] = motion[:, 2:].T
    else:
        columns[2:4] = np.array([v.velocity for v in others], dtype=float).T
        columns[4] = [float(v.LENGTH) for v in others]
        columns[5] = [float(v.WIDTH) for v in others]
    return TrueStates.from_columns(np.array(ids, dtype=np.int64), columns)


_MOTION = operator.attrgetter("speed", "heading", "LENGTH", "WIDTH")
"""What highway-env's vehicles give for their speeds and size."""


def _plain_velocity(cls: type) -> bool:
    """Whether ``cls`` has highway-env's own ``velocity`` (speed times (cos, sin) of the
    heading), which :func:`true_states_from_road` computes for all vehicles at once."""
    plain = _PLAIN_VELOCITY.get(cls)
    if plain is None:
        from highway_env.vehicle.kinematics import Vehicle
        from highway_env.vehicle.objects import RoadObject

        plain = _PLAIN_VELOCITY[cls] = (
            getattr(cls, "velocity", None) in (Vehicle.velocity, RoadObject.velocity)
            and getattr(cls, "direction", None) is RoadObject.direction)
    return plain


_PLAIN_VELOCITY: dict[type, bool] = {}
