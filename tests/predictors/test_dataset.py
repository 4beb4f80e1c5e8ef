from __future__ import annotations

import numpy as np
import pytest

from predictors.data.synthetic import synthetic_traffic
from predictors.dataset import (
    GAP_FEATURES,
    HEADING_SPEED_FLOOR_MPS,
    LAYOUTS,
    FeatureLayout,
    RowArrays,
    feature_matrix,
    get_layout,
    row_features,
    rows_from_tracks,
    rows_from_trajectories,
    trailing_slope,
    trailing_slopes_at,
)
from predictors.features import compute_features
from predictors.labelling import Runs, find_runs_of
from predictors.messages import Track
from predictors.road import LaneLayout


def test_row_features_match_compute_features_on_positions_and_gaps() -> None:
    trajectories, _ = synthetic_traffic(80, 100, seed=3)
    reference = compute_features(trajectories)
    ours = row_features(rows_from_trajectories(trajectories), trajectories.lanes)
    for name in ("lateral_offset_m", "lateral_offset_lanes", "longitudinal_position_m",
                 "left_lane_exists", "right_lane_exists", "speed_mps", *GAP_FEATURES,
                 "front_speed_mps", "left_rear_speed_mps"):
        np.testing.assert_allclose(ours[name], reference[name].to_numpy(), atol=1e-9,
                                   err_msg=name)


def test_trailing_slope_recovers_a_ramp_and_ignores_other_runs() -> None:
    values = np.concatenate([np.arange(20) * 0.3, 100 + np.zeros(5)])
    runs = Runs(np.repeat([0, 20], [20, 5]), np.repeat([20, 25], [20, 5]))
    slope = trailing_slope(values, runs, window=10, dt_s=0.1)
    np.testing.assert_allclose(slope[1:20], 3.0)  # 0.3 per 0.1 s frame
    np.testing.assert_allclose(slope[20:], 0.0)


def test_trailing_slope_equals_a_least_squares_fit_over_each_trailing_window() -> None:
    rng = np.random.default_rng(4)
    assert trailing_slope(np.array([1.0, 2.0]), Runs(np.zeros(2, int), np.full(2, 2)),
                          window=10, dt_s=0.1).tolist() == [0.0, 10.0]  # fewer rows than the window
    lengths = [1, 3, 12, 25]  # a run shorter than the window, one longer
    values = rng.normal(0.0, 2.0, sum(lengths))
    starts = np.repeat(np.cumsum([0, *lengths[:-1]]), lengths)
    runs = Runs(starts, np.repeat(np.cumsum(lengths), lengths))
    slope = trailing_slope(values, runs, window=10, dt_s=0.1)
    for i in range(values.size):
        first = max(starts[i], i - 9)
        if first == i:
            assert slope[i] == 0.0
            continue
        fit = np.polyfit(0.1 * np.arange(first, i + 1), values[first:i + 1], 1)[0]
        assert slope[i] == pytest.approx(fit, rel=1e-9, abs=1e-9)


def test_features_are_causal() -> None:
    trajectories, _ = synthetic_traffic(30, 80, seed=1)
    rows = rows_from_trajectories(trajectories)
    layout = get_layout("lane_relative")
    before = feature_matrix(rows, trajectories.lanes, layout)
    # Move every vehicle sideways from frame 60 on: earlier rows must not change.
    late = rows.frame >= 60
    moved = type(rows)(rows.vehicle_id, rows.frame, rows.s_m, rows.d_m + 1.0 * late,
                       rows.speed_mps, rows.lane_id)
    after = feature_matrix(moved, trajectories.lanes, layout)
    np.testing.assert_array_equal(before[~late], after[~late])
    assert not np.allclose(before[late], after[late])


def test_features_from_tracks_equal_features_from_the_table() -> None:
    trajectories, _ = synthetic_traffic(12, 40, seed=2)
    table = trajectories.table
    tracks = []
    for vid, rows in table.groupby("vehicle_id"):
        history = np.column_stack([rows.time_s, rows.s_m, rows.d_m, rows.speed_mps,
                                   np.zeros(len(rows))])
        tracks.append(Track(int(vid), history[-1, 1:], np.eye(4), history))
    from_tracks = rows_from_tracks(tracks, trajectories.lanes)
    layout = get_layout("lane_relative")
    # Lane ids come from the positions for tracks, as in the recorder for clean data.
    np.testing.assert_array_equal(from_tracks.lane_id, table["lane_id"].to_numpy())
    np.testing.assert_allclose(feature_matrix(from_tracks, trajectories.lanes, layout),
                               feature_matrix(rows_from_trajectories(trajectories),
                                              trajectories.lanes, layout), atol=1e-5)


def test_rows_from_tracks_sort_by_vehicle_and_frame_and_drop_repeated_frames() -> None:
    t = np.arange(5) * 0.1
    def track(track_id: int, times: np.ndarray, s0: float) -> Track:
        history = np.column_stack([times, s0 + 20.0 * times, np.full(times.size, 1.8),
                                   np.full(times.size, 20.0), np.zeros(times.size)])
        return Track(track_id, history[-1, 1:], np.eye(4), history)

    lanes = LaneLayout.uniform(2, 3.6)
    tidy = rows_from_tracks([track(1, t, 0.0), track(2, t, 50.0), track(3, t, 90.0)], lanes)
    repeated = np.concatenate([t[:3], t[2:3], t[3:]])  # frame 2 twice
    messy = rows_from_tracks([track(3, t, 90.0), track(1, t[::-1], 0.0),
                              track(2, repeated, 50.0)], lanes)
    for name in ("vehicle_id", "frame", "s_m", "d_m", "speed_mps", "lane_id"):
        np.testing.assert_array_equal(getattr(messy, name), getattr(tidy, name), err_msg=name)
    assert tidy.vehicle_id.tolist() == [1] * 5 + [2] * 5 + [3] * 5


def test_layouts_are_named_and_the_paper_layout_is_a_to_l() -> None:
    assert get_layout("paper").features[:4] == (
        "acceleration_mps2", "heading_rad", "lateral_offset_m", "longitudinal_position_m")
    assert "longitudinal_position_m" not in get_layout("lane_relative").features
    assert len(get_layout("dsa_dlc").group("factors")) == 10
    for layout in LAYOUTS.values():
        assert len(set(layout.features)) == len(layout.features)
    with pytest.raises(ValueError, match="unknown feature layout 'nope'"):
        get_layout("nope")


def test_track_rows_carry_the_speed_magnitude_not_its_longitudinal_part() -> None:
    # 25 m/s along a heading that swings to 0.1 rad (a lane change): the recorded speed
    # (highway-env vehicle.speed) stays 25 and the car does not brake
    lanes = LaneLayout.uniform(3, 4.0)
    t = 0.1 * np.arange(10)
    heading = np.linspace(0.0, 0.1, t.size)
    s_dot, d_dot = 25.0 * np.cos(heading), 25.0 * np.sin(heading)
    history = np.column_stack([t, 25.0 * t, 6.0 + np.cumsum(d_dot) * 0.1, s_dot, d_dot])
    rows = rows_from_tracks([Track(1, history[-1, 1:], np.eye(4), history)], lanes)
    np.testing.assert_allclose(rows.speed_mps, 25.0)
    features = row_features(rows, lanes)
    np.testing.assert_allclose(features["acceleration_mps2"], 0.0, atol=1e-9)


def test_heading_of_a_standing_vehicle_stays_small_under_position_noise() -> None:
    # A car standing in its lane, positions jittered by 0.3 m of sensing noise: the
    # trailing slope reads a lateral speed of a few tenths of a m/s, which over a
    # speed of ~0 would be a heading of up to +-90 degrees.
    lanes = LaneLayout.uniform(3, 3.7)
    rng = np.random.default_rng(5)
    n = 60
    rows = RowArrays(np.ones(n, dtype=np.int64), np.arange(n, dtype=np.int64),
                     100.0 + rng.normal(0.0, 0.3, n), 5.55 + rng.normal(0.0, 0.3, n),
                     np.zeros(n), np.full(n, 2, dtype=np.int64))
    features = row_features(rows, lanes)
    lateral = features["lateral_speed_mps"]
    # Without the floor (speed 0.1 m/s) these rows read headings near +-1.5 rad.
    assert np.abs(features["heading_rad"]).max() < 0.5
    assert np.median(np.abs(features["heading_rad"])) < 0.05
    np.testing.assert_allclose(features["heading_rad"],
                               np.arctan2(lateral, HEADING_SPEED_FLOOR_MPS))
    # At highway speed the heading is the plain atan2 of the velocity.
    fast = RowArrays(rows.vehicle_id, rows.frame, rows.s_m, rows.d_m, np.full(n, 25.0),
                     rows.lane_id)
    np.testing.assert_allclose(row_features(fast, lanes)["heading_rad"],
                               np.arctan2(row_features(fast, lanes)["lateral_speed_mps"], 25.0))


def test_row_features_for_given_layouts_are_those_of_the_full_set() -> None:
    trajectories, _ = synthetic_traffic(20, 40, seed=2)
    rows = rows_from_trajectories(trajectories)
    full = row_features(rows, trajectories.lanes)
    for layout in LAYOUTS.values():
        some = row_features(rows, trajectories.lanes, layouts=[layout])
        for name in layout.features:
            np.testing.assert_array_equal(some[name], full[name], err_msg=name)


def test_row_features_at_some_rows_equal_the_full_features_at_those_rows() -> None:
    trajectories, _ = synthetic_traffic(20, 40, seed=4)
    rows = rows_from_trajectories(trajectories)
    full = row_features(rows, trajectories.lanes)
    at = np.random.default_rng(0).integers(0, len(rows), 300)  # repeats included
    own_dop = FeatureLayout("own_dop", (("own_dop", get_layout("dsa_dlc").group("own_dop")),))
    for layouts in (None, [get_layout("lane_relative")], [get_layout("lane_relative"), own_dop]):
        some = row_features(rows, trajectories.lanes, layouts=layouts, at=at)
        assert layouts is None or {f for la in layouts for f in la.features} <= set(some)
        for name, values in some.items():
            np.testing.assert_array_equal(values, full[name][at], err_msg=name)


def test_trailing_slope_at_some_rows_equals_the_full_slopes_at_those_rows() -> None:
    trajectories, _ = synthetic_traffic(10, 30, seed=5)
    rows = rows_from_trajectories(trajectories)
    runs = find_runs_of(rows.vehicle_id, rows.frame)
    at = np.arange(0, len(rows), 7)
    np.testing.assert_array_equal(trailing_slope(rows.d_m, runs, 10, 0.1, at),
                                  trailing_slope(rows.d_m, runs, 10, 0.1)[at])
    together = trailing_slopes_at(((rows.d_m, 10), (rows.speed_mps, 5), (rows.s_m, 1)), runs,
                                  0.1, at)
    for got, values, window in zip(together, (rows.d_m, rows.speed_mps, rows.s_m), (10, 5, 1),
                                   strict=True):
        np.testing.assert_array_equal(got, trailing_slope(values, runs, window, 0.1)[at])


def _three_car_rows() -> tuple[RowArrays, LaneLayout]:
    """Vehicle 1 in lane 2, vehicle 2 30 m ahead of it, vehicle 3 far (150 m) ahead in lane 1."""
    lanes = LaneLayout.uniform(3, 3.6)
    frames = np.arange(5)
    ids = np.repeat([1, 2, 3], 5)
    s = np.concatenate([20 * 0.1 * frames, 30 + 20 * 0.1 * frames, 150 + 20 * 0.1 * frames])
    lane = np.repeat([2, 2, 1], 5)
    d = lanes.lane_center_m(lane)
    return RowArrays(ids, np.tile(frames, 3), s, d, np.full(15, 20.0), lane), lanes


def test_presence_flags_and_neutral_gaps_tell_absent_from_far() -> None:
    rows, lanes = _three_car_rows()
    values = row_features(rows, lanes)
    ego = 4  # vehicle 1, last frame
    assert values["present_front"][ego] == 1.0
    assert values["gap_or_neutral_front_m"][ego] == pytest.approx(30.0)
    # 150 m ahead is beyond the 100 m range: absent, with the neutral gap (not 100 m).
    assert values["present_left_front"][ego] == 0.0
    assert values["gap_left_front_m"][ego] == pytest.approx(100.0)
    assert values["gap_or_neutral_left_front_m"][ego] == pytest.approx(50.0)
    # No lane to the right of lane 3 would read 0 m; lane 2 has a right lane, empty.
    assert values["present_right_rear"][ego] == 0.0
    assert values["gap_or_neutral_right_rear_m"][ego] == pytest.approx(50.0)
    for name in ("presence", "ego_front"):
        layout = get_layout(name)
        assert feature_matrix(rows, lanes, layout).shape == (15, len(layout.features))


def test_invisible_vehicles_are_no_ones_neighbour_but_keep_their_own_features() -> None:
    rows, lanes = _three_car_rows()
    visible = rows.vehicle_id != 2
    hidden = row_features(rows, lanes, visible=visible)
    full = row_features(rows, lanes)
    ego = 4
    assert full["present_front"][ego] == 1.0 and hidden["present_front"][ego] == 0.0
    assert hidden["gap_front_m"][ego] == pytest.approx(100.0)
    assert hidden["rel_speed_front_mps"][ego] == 0.0
    # Vehicle 2 itself still sees vehicle 1 behind it.
    assert hidden["present_rear"][9] == 1.0
    assert hidden["gap_rear_m"][9] == pytest.approx(30.0)
    nobody = row_features(rows, lanes, visible=np.zeros(15, dtype=bool))
    assert all(nobody[f"present_{slot}"].max() == 0.0 for slot in
               ("front", "rear", "left_front", "left_rear", "right_front", "right_rear"))


def test_neighbour_search_with_a_visibility_mask_finds_the_nearest_visible_vehicle() -> None:
    from predictors.features import neighbour_row_matrix

    rng = np.random.default_rng(2)
    n = 400
    frame, lane = rng.integers(0, 5, n), rng.integers(1, 4, n)
    s = rng.uniform(0.0, 500.0, n)
    visible = rng.random(n) < 0.5
    found = neighbour_row_matrix(frame, lane, s, 3, visible=visible)
    assert visible[found[found >= 0]].all()
    # Brute force for the own-lane front and rear slots.
    for i in range(n):
        same = visible & (frame == frame[i]) & (lane == lane[i]) & (np.arange(n) != i)
        ahead = np.flatnonzero(same & (s > s[i]))
        behind = np.flatnonzero(same & (s < s[i]))
        assert found[0, i] == (ahead[np.argmin(s[ahead])] if ahead.size else -1)
        assert found[1, i] == (behind[np.argmax(s[behind])] if behind.size else -1)


def test_select_features_gives_the_float32_of_the_stacked_columns() -> None:
    """Each column cast in place: the same float32 values as stacking the float64
    columns and casting the matrix (round-off, NaN, infinities and flags alike)."""
    from predictors.dataset import FeatureLayout, select_features

    rng = np.random.default_rng(8)
    values = {"a": rng.normal(0.0, 1e6, 50), "b": rng.random(50) < 0.5,
              "c": np.array([np.nan, np.inf, -np.inf, 1e-40, 1e30] + [0.1] * 45),
              "unused": np.zeros(50)}
    layout = FeatureLayout("test", (("one", ("c", "a")), ("two", ("b",))))
    got = select_features(values, layout)
    expected = np.stack([values["c"], values["a"], values["b"]], axis=1).astype(np.float32)
    assert got.dtype == np.float32 and got.shape == (50, 3)
    np.testing.assert_array_equal(got, expected)
    assert layout.features == ("c", "a", "b")
    with pytest.raises(ValueError, match=r"layout 'test2' asks for unknown feature\(s\) \['d'\]"):
        select_features(values, FeatureLayout("test2", (("one", ("a", "d")),)))
    with pytest.raises(ValueError, match="layout 'empty' has no features"):
        select_features(values, FeatureLayout("empty", ()))
