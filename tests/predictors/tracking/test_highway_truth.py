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


def _busy_road() -> tuple[Road, Vehicle]:
    road = Road(network=RoadNetwork.straight_road_network(4), np_random=np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for k in range(30):
        lane = road.network.get_lane(("0", "1", int(rng.integers(4))))
        road.vehicles.append(Vehicle(road, lane.position(10.0 * k, rng.uniform(-1, 1)),
                                     heading=rng.uniform(-0.3, 0.3), speed=rng.uniform(0, 35)))
    return road, road.vehicles[12]


def test_the_states_are_highway_env_s_velocity_bit_for_bit() -> None:
    road, ego = _busy_road()
    truth = true_states_from_road(road, ego)
    others = [v for v in road.vehicles if v is not ego]
    velocity = np.array([v.velocity for v in others])
    assert truth.s_dot.tobytes() == np.ascontiguousarray(velocity[:, 0]).tobytes()
    assert truth.d_dot.tobytes() == np.ascontiguousarray(velocity[:, 1]).tobytes()
    np.testing.assert_array_equal(truth.states, np.stack(
        [truth.s, truth.d, truth.s_dot, truth.d_dot], axis=1))
    with pytest.raises(ValueError, match="read-only"):
        truth.states[0, 0] = 1.0  # built once and shared by its readers


class _SlidingVehicle(Vehicle):
    """A vehicle whose velocity is not speed along its heading."""

    @property
    def velocity(self) -> np.ndarray:
        return np.array([self.speed, 1.5])


def test_a_vehicle_with_its_own_velocity_is_read_through_it() -> None:
    road, ego = _busy_road()
    road.vehicles.append(_SlidingVehicle(road, np.array([50.0, 4.0]), heading=0.2, speed=20.0))
    truth = true_states_from_road(road, ego)
    assert truth.s_dot[-1] == 20.0 and truth.d_dot[-1] == 1.5


def test_a_nan_state_is_refused_naming_the_field() -> None:
    road, ego = _busy_road()
    road.vehicles[3].speed = float("nan")
    with pytest.raises(ValueError, match="TrueStates s_dot contains NaN"):
        true_states_from_road(road, ego)
