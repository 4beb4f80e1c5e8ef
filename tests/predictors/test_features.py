from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from predictors.data.schema import make_trajectories
from predictors.data.synthetic import synthetic_traffic, vehicle_rows
from predictors.features import (
    EGO_FEATURES,
    NEIGHBOUR_FEATURES,
    NEIGHBOUR_SLOTS,
    NO_LANE_GAP_M,
    NO_VEHICLE_GAP_M,
    PAPER_FEATURES,
    compute_features,
    find_neighbours,
)
from predictors.road import LaneLayout

LANES = LaneLayout.uniform(3, 3.7)


def scene(vehicles: dict[int, tuple[int, float]]) -> pd.DataFrame:
    """One frame; vehicles: id -> (lane id, s)."""
    return pd.concat([
        vehicle_rows(i, 0, 1, lane_id=lane, speed_mps=20.0 + i, lanes=LANES, s0_m=s)
        for i, (lane, s) in vehicles.items()
    ])


def test_the_paper_layout_is_a_to_l() -> None:
    assert len(EGO_FEATURES) == 4 and len(NEIGHBOUR_FEATURES) == 8
    assert PAPER_FEATURES[:2] == ("acceleration_mps2", "heading_rad")
    assert PAPER_FEATURES[4:6] == ("left_lane_exists", "right_lane_exists")


def test_gaps_to_the_six_neighbours() -> None:
    table = scene({1: (2, 100.0), 2: (2, 130.0), 3: (2, 80.0), 4: (1, 112.0), 5: (1, 60.0),
                   6: (3, 101.0), 7: (1, 140.0), 8: (2, 250.0)})
    trajectories = make_trajectories(table, LANES)
    features = compute_features(trajectories).iloc[0]  # vehicle 1, the middle lane
    assert features["gap_front_m"] == pytest.approx(30.0)
    assert features["gap_rear_m"] == pytest.approx(20.0)
    assert features["gap_left_front_m"] == pytest.approx(12.0)  # not 140: the nearest
    assert features["gap_left_rear_m"] == pytest.approx(40.0)
    assert features["gap_right_front_m"] == pytest.approx(1.0)
    assert features["gap_right_rear_m"] == NO_VEHICLE_GAP_M  # nobody behind on the right
    assert features["left_lane_exists"] == 1.0 and features["right_lane_exists"] == 1.0
    assert features["front_speed_mps"] == pytest.approx(22.0)
    assert features["right_rear_speed_mps"] == pytest.approx(21.0)  # none: own speed


def test_no_lane_means_no_room_and_far_vehicles_look_absent() -> None:
    table = scene({1: (1, 100.0), 2: (1, 500.0)})
    features = compute_features(make_trajectories(table, LANES)).iloc[0]
    assert features["left_lane_exists"] == 0.0
    assert features["gap_left_front_m"] == NO_LANE_GAP_M
    assert features["gap_left_rear_m"] == NO_LANE_GAP_M
    assert features["gap_front_m"] == NO_VEHICLE_GAP_M  # 400 m away: capped


def test_vectorised_neighbours_match_a_brute_force_search() -> None:
    trajectories, _ = synthetic_traffic(150, 80, lanes=LaneLayout.uniform(4, 3.7), seed=9)
    table = trajectories.table
    neighbours = find_neighbours(trajectories)
    rng = np.random.default_rng(0)
    for row in rng.choice(len(table), 200, replace=False):
        me = table.iloc[row]
        same_frame = table[(table.frame == me.frame) & (table.index != row)]
        for slot in NEIGHBOUR_SLOTS:
            lane = me.lane_id + (-1 if slot.startswith("left") else 1 if slot.startswith("right")
                                 else 0)
            others = same_frame[same_frame.lane_id == lane]
            if slot.endswith("front"):
                others = others[others.s_m >= me.s_m]
                expected = others.s_m.idxmin() if len(others) else -1
            else:
                others = others[others.s_m < me.s_m]
                expected = others.s_m.idxmax() if len(others) else -1
            assert neighbours.rows[slot][row] == expected, (row, slot)


def test_lateral_offset_and_heading_follow_the_lane() -> None:
    rows = vehicle_rows(1, 0, 50, lane_id=2, speed_mps=20.0, lanes=LANES)
    rows["d_m"] += 0.5  # half a metre right of the centre, driving straight
    features = compute_features(make_trajectories(rows, LANES))
    np.testing.assert_allclose(features["lateral_offset_m"], 0.5)
    np.testing.assert_allclose(features["lateral_offset_lanes"], 0.5 / 3.7)
    np.testing.assert_allclose(features["heading_rad"], 0.0, atol=1e-12)
