"""highway-env's road in road coordinates."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from predictors.road import LaneLayout
from predictors.tracking.highway_truth import true_states_from_road


def test_highway_env_lanes_map_to_road_coordinates() -> None:
    road = Road(network=RoadNetwork.straight_road_network(4), np_random=np.random.default_rng(0))
    ego = Vehicle(road, road.network.get_lane(("0", "1", 1)).position(50.0, 0.0), speed=25.0)
    left = Vehicle(road, road.network.get_lane(("0", "1", 0)).position(80.0, 0.0), speed=20.0)
    right = Vehicle(road, road.network.get_lane(("0", "1", 3)).position(30.0, 0.0),
                    heading=0.1, speed=30.0)
    road.vehicles.extend([ego, left, right])
    truth = true_states_from_road(road, ego)
    np.testing.assert_array_equal(truth.ids, [1, 2])
    lanes = LaneLayout.uniform(4, 4.0)
    # highway-env lane 0 is the leftmost lane, project lane id 1.
    np.testing.assert_array_equal(lanes.lane_at(truth.d), [1, 4])
    np.testing.assert_allclose(truth.s, [80.0, 30.0])
    np.testing.assert_allclose(truth.d, lanes.lane_center_m(np.array([1, 4])))
    np.testing.assert_allclose(truth.s_dot, [20.0, 30.0 * np.cos(0.1)])
    assert truth.d_dot[1] == pytest.approx(30.0 * np.sin(0.1))  # heading > 0 moves right
