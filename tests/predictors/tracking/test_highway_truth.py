"""highway-env's road in road coordinates, and the evaluation metrics."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from predictors.messages import Track
from predictors.road import LaneLayout
from predictors.tracking.highway_truth import true_states_from_road
from predictors.tracking.metrics import TrackingEvaluator
from predictors.tracking.sensing import Detections, TrueStates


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


def _track(track_id: int, s: float, d: float) -> Track:
    mean = np.array([s, d, 25.0, 0.0])
    return Track(track_id, mean, np.eye(4), np.r_[0.0, mean][None])


def test_evaluator_counts_an_id_switch_and_coverage() -> None:
    truth = TrueStates(*(np.array([v]) for v in (5, 10.0, 6.0, 25.0, 0.0, 5.0, 2.0)))
    no_detections = Detections.from_array(np.zeros((0, 4)))
    evaluator = TrackingEvaluator(radius_m=60.0)
    evaluator.add_scan(truth, 0.0, [_track(1, 10.5, 6.0)], no_detections, 0.1)
    evaluator.add_scan(truth, 0.0, [_track(1, 10.2, 6.1), _track(2, 10.0, 6.0)],
                       no_detections, 0.1)  # keeps track 1 while it stays close
    evaluator.add_scan(truth, 0.0, [_track(2, 10.0, 6.0)], no_detections, 0.1)  # switch
    evaluator.add_scan(truth, 0.0, [], no_detections, 0.1)  # uncovered
    figures = evaluator.figures()
    assert figures.id_switches == 1
    assert figures.coverage == pytest.approx(0.75)
    assert figures.pos_rmse_m == pytest.approx(np.sqrt((0.25 + 0.05 + 0.0) / 3))
