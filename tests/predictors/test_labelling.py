from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from predictors.data.schema import make_trajectories
from predictors.data.synthetic import SyntheticLaneChange, synthetic_traffic, vehicle_rows
from predictors.labelling import (
    LabellingSettings,
    SplitSettings,
    balance_segments,
    label_lane_changes,
    make_segments,
    split_by_time,
)
from predictors.messages import KEEP, LEFT, RIGHT
from predictors.road import LaneLayout

LANES = LaneLayout.uniform(3, 3.7)


def one_lane_change(lanes: int, duration_s: float = 4.0):  # noqa: ANN201 - test helper
    change = SyntheticLaneChange(vehicle_id=7, lanes=lanes, centre_frame=100,
                                 duration_s=duration_s)
    rows = vehicle_rows(7, 0, 200, lane_id=2, speed_mps=25.0, lanes=LANES, lane_change=change)
    return make_trajectories(rows, LANES)


@pytest.mark.parametrize(("lanes", "label"), [(-1, LEFT), (1, RIGHT)])
def test_a_lane_change_is_labelled_from_its_start_to_its_end(lanes: int, label: int) -> None:
    settings = LabellingSettings(theta_bound_rad=0.02)
    labels = label_lane_changes(one_lane_change(lanes), settings)
    assert len(labels.lane_changes) == 1
    change = labels.lane_changes.iloc[0]
    # The cosine profile crosses the divider at its centre, frame 100.
    assert change["change_frame"] in (100, 101)
    assert change["direction"] == ("left" if lanes < 0 else "right")
    # Start and end: where |heading| reaches the bound, within 2 s of the point.
    steering = np.abs(labels.heading_rad) >= settings.theta_bound_rad
    expected = np.flatnonzero(steering)
    assert change["start_row"] == expected[0]
    assert change["end_row"] == expected[-1]
    assert 100 - 20 <= change["start_frame"] < change["change_frame"] < change["end_frame"] <= 120
    inside = np.zeros(200, dtype=bool)
    inside[change["start_row"]: change["end_row"] + 1] = True
    assert (labels.label[inside] == label).all()
    assert (labels.label[~inside] == KEEP).all()


def test_a_slow_lane_change_is_cut_at_two_seconds_around_the_point() -> None:
    # A 10 s manoeuvre steers for longer than the +-2 s window the paper searches.
    labels = label_lane_changes(one_lane_change(-1, duration_s=10.0),
                                LabellingSettings(theta_bound_rad=0.005))
    change = labels.lane_changes.iloc[0]
    assert change["change_frame"] - change["start_frame"] == 20
    assert change["end_frame"] - change["change_frame"] == 20


def test_keeping_the_lane_gives_no_lane_change() -> None:
    rows = vehicle_rows(1, 0, 100, lane_id=2, speed_mps=20.0, lanes=LANES)
    labels = label_lane_changes(make_trajectories(rows, LANES))
    assert labels.lane_changes.empty
    assert (labels.label == KEEP).all()


def test_one_frame_lane_id_flicker_is_not_a_lane_change() -> None:
    rows = vehicle_rows(1, 0, 100, lane_id=2, speed_mps=20.0, lanes=LANES)
    rows.loc[50, "lane_id"] = 3
    labels = label_lane_changes(make_trajectories(rows, LANES))
    assert labels.lane_changes.empty


def test_a_jump_of_two_lane_ids_is_not_a_lane_change() -> None:
    rows = vehicle_rows(1, 0, 100, lane_id=1, speed_mps=20.0, lanes=LANES)
    rows.loc[50:, "lane_id"] = 3
    assert label_lane_changes(make_trajectories(rows, LANES)).lane_changes.empty


def test_synthetic_traffic_lane_changes_are_all_found() -> None:
    trajectories, manoeuvres = synthetic_traffic(200, 150, seed=4)
    labels = label_lane_changes(trajectories)
    found = labels.lane_changes.set_index("vehicle_id")
    assert sorted(found.index) == sorted(m.vehicle_id for m in manoeuvres)
    for m in manoeuvres[:20]:
        assert found.loc[m.vehicle_id, "direction"] == ("left" if m.lanes < 0 else "right")
        assert abs(found.loc[m.vehicle_id, "change_frame"] - m.centre_frame) <= 1


def test_segments_take_the_label_of_their_last_step_and_never_span_two_vehicles() -> None:
    first = vehicle_rows(1, 0, 30, lane_id=2, speed_mps=20.0, lanes=LANES)
    second = vehicle_rows(2, 0, 10, lane_id=1, speed_mps=20.0, lanes=LANES)
    labels = label_lane_changes(make_trajectories(pd.concat([first, second]), LANES))
    labels.label[25] = LEFT  # a hand-set label on vehicle 1's 26th frame
    segments = make_segments(labels, history=12)
    assert len(segments) == (30 - 11) + 0  # vehicle 2 has only 10 frames
    rows = segments.rows()
    assert rows.shape == (19, 12)
    assert (rows[:, -1] == segments.end_row).all()
    assert segments.label[segments.end_row == 25] == LEFT
    assert segments.counts() == {"left": 1, "keep": 18, "right": 0}


def test_a_gap_in_frames_breaks_segments() -> None:
    rows = vehicle_rows(1, 0, 20, lane_id=2, speed_mps=20.0, lanes=LANES)
    rows = rows[rows["frame"] != 10]
    labels = label_lane_changes(make_trajectories(rows, LANES))
    # Frames 0-9 and 11-19: 10 and 9 frames, so windows of 6: 5 + 4.
    assert len(make_segments(labels, history=6)) == 9


def test_balancing_draws_the_same_number_from_each_pool_reproducibly() -> None:
    trajectories, _ = synthetic_traffic(300, 150, seed=2)
    segments = make_segments(label_lane_changes(trajectories), history=9)
    counts = segments.counts()
    balanced = balance_segments(segments, seed=5)
    n = min(counts.values())
    assert balanced.counts() == {"left": n, "keep": n, "right": n}
    again = balance_segments(segments, seed=5)
    np.testing.assert_array_equal(balanced.end_row, again.end_row)
    assert len(np.unique(balanced.end_row)) == 3 * n
    assert balance_segments(segments, per_class=10, seed=1).counts()["keep"] == 10
    with pytest.raises(ValueError, match="cannot draw"):
        balance_segments(segments, per_class=counts["keep"] + 1)


def test_time_split_keeps_each_vehicle_on_one_side() -> None:
    lanes = LaneLayout.uniform(2, 3.7)
    rows = [vehicle_rows(i + 1, first_frame=i * 100, frames=300, lane_id=1 + i % 2,
                         speed_mps=20.0, lanes=lanes) for i in range(40)]
    trajectories = make_trajectories(pd.concat(rows), lanes)
    split = split_by_time(trajectories, SplitSettings(drop_first_s=60.0, test_s=60.0))
    parts = [set(split.train_vehicles), set(split.test_vehicles), set(split.dropped_vehicles)]
    assert not (parts[0] & parts[1]) and not (parts[0] & parts[2]) and not (parts[1] & parts[2])
    assert set().union(*parts) == set(range(1, 41))
    table = trajectories.table
    midpoint = table.groupby("vehicle_id")["time_s"].agg(lambda t: (t.min() + t.max()) / 2)
    assert (midpoint[split.test_vehicles].between(60.0, 120.0, inclusive="left")).all()
    assert (midpoint[split.train_vehicles] >= 120.0).all()
    test_rows = split.rows(trajectories, "test")
    assert set(table.loc[test_rows, "vehicle_id"]) == parts[1]


def test_time_split_of_a_short_recording_explains_itself() -> None:
    rows = vehicle_rows(1, 0, 100, lane_id=1, speed_mps=20.0, lanes=LANES)
    with pytest.raises(ValueError, match="recording spans 10 s"):
        split_by_time(make_trajectories(rows, LANES))


def test_settings_reject_unknown_keys() -> None:
    with pytest.raises(ValueError, match=r"labelling: unknown key\(s\) \['theta_bund'\]"):
        LabellingSettings.from_dict({"theta_bund": 0.1})
    with pytest.raises(ValueError, match="theta_bound_rad must be a finite number"):
        LabellingSettings(theta_bound_rad=float("nan"))
