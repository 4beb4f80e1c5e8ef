"""The compiled lookups of the online features against the numpy functions they stand
for: the same bits, or the intent model's inputs (and the planner's decisions) move."""

from __future__ import annotations

import numpy as np
import pytest

from predictors.compiled import slopes_and_neighbours_at
from predictors.dataset import (
    ACCELERATION_WINDOW,
    LATERAL_SPEED_WINDOW,
    FeatureLayout,
    RowArrays,
    row_features,
    trailing_slopes_at,
)
from predictors.features import NEIGHBOUR_SLOTS, neighbour_row_matrix
from predictors.labelling import find_runs_of
from predictors.road import LaneLayout

FRAME_DT_S = 0.1


def _rows(rng: np.random.Generator, vehicles: int = 30) -> RowArrays:
    """Histories of 1-30 frames, some with a frame missing (two runs), on 4 lanes;
    some cars at the same position as another (ties in the neighbour search)."""
    ids, frames, s, d, speed = [], [], [], [], []
    for vehicle in range(1, vehicles + 1):
        count = int(rng.integers(1, 31))
        frame = 100 + np.arange(count) + int(rng.integers(0, 5))
        if count > 5 and rng.random() < 0.3:
            frame[count // 2:] += 1  # a missed scan splits the history
        ids.append(np.full(count, vehicle))
        frames.append(frame)
        position = rng.uniform(0, 300) + 25.0 * 0.1 * np.arange(count)
        if vehicle > 1 and rng.random() < 0.2:
            position = s[-1][:count].copy() if s[-1].size >= count else position
        s.append(np.round(position, 1)[:count])
        d.append(rng.uniform(0.0, 14.8) + rng.normal(0, 0.2, count))
        speed.append(rng.uniform(15, 30) + rng.normal(0, 0.5, count))
    lanes = LaneLayout.uniform(4, 3.7)
    d_all = np.concatenate(d)
    return RowArrays(np.concatenate(ids).astype(np.int64), np.concatenate(frames).astype(np.int64),
                     np.concatenate(s), d_all, np.concatenate(speed),
                     np.asarray(lanes.lane_at(d_all), dtype=np.int64))


@pytest.mark.parametrize("seed", range(8))
def test_slopes_and_neighbours_equal_the_numpy_lookups(seed):
    rng = np.random.default_rng(seed)
    rows = _rows(rng)
    at = rng.integers(0, len(rows.s_m), 300).astype(np.int64)
    for slots in ((0,), (0, 1, 2, 3, 4, 5), (1, 4)):
        lateral, acceleration, found = slopes_and_neighbours_at(
            rows.vehicle_id, rows.frame, rows.s_m, rows.d_m, rows.speed_mps, rows.lane_id, 4,
            at, np.array(slots, dtype=np.int64), LATERAL_SPEED_WINDOW, ACCELERATION_WINDOW,
            FRAME_DT_S)
        ref_lateral, ref_acceleration = trailing_slopes_at(
            ((rows.d_m, LATERAL_SPEED_WINDOW), (rows.speed_mps, ACCELERATION_WINDOW)),
            find_runs_of(rows.vehicle_id, rows.frame), FRAME_DT_S, at)
        np.testing.assert_array_equal(lateral, ref_lateral)
        np.testing.assert_array_equal(acceleration, ref_acceleration)
        np.testing.assert_array_equal(found, neighbour_row_matrix(
            rows.frame, rows.lane_id, rows.s_m, 4, at, None, slots))
        assert (found >= 0).any() and (found < 0).any()
    assert (lateral == 0.0).any() and (lateral != 0.0).any()  # first rows of runs, and others


def test_online_features_equal_the_reference_path():
    # row_features with `at` takes the compiled lookups; with `visible` (every row
    # visible: the same neighbours) it takes the numpy ones
    rng = np.random.default_rng(11)
    rows = _rows(rng, vehicles=40)
    lanes = LaneLayout.uniform(4, 3.7)
    at = rng.integers(0, len(rows.s_m), 250)
    every_row = np.ones(len(rows.s_m), dtype=bool)
    layout = FeatureLayout("test", (
        ("ego", ("lateral_offset_lanes", "heading_rad", "lateral_speed_mps",
                 "acceleration_mps2", "speed_mps", "lane_width_m")),
        ("neighbours", tuple(f"gap_or_neutral_{slot}_m" for slot in NEIGHBOUR_SLOTS)
         + tuple(f"rel_speed_{slot}_mps" for slot in NEIGHBOUR_SLOTS)
         + tuple(f"present_{slot}" for slot in NEIGHBOUR_SLOTS))))
    fast = row_features(rows, lanes, layouts=[layout], at=at)
    reference = row_features(rows, lanes, layouts=[layout], at=at, visible=every_row)
    assert fast.keys() == reference.keys()
    for name in fast:
        np.testing.assert_array_equal(fast[name], reference[name], err_msg=name)


def test_no_rows_and_single_rows():
    empty = np.zeros(0, dtype=np.int64)
    lateral, acceleration, found = slopes_and_neighbours_at(
        empty, empty, np.zeros(0), np.zeros(0), np.zeros(0), empty, 4, empty,
        np.array([0], dtype=np.int64), LATERAL_SPEED_WINDOW, ACCELERATION_WINDOW, FRAME_DT_S)
    assert lateral.shape == acceleration.shape == (0,) and found.shape == (1, 0)
    one = np.array([0], dtype=np.int64)
    lateral, acceleration, found = slopes_and_neighbours_at(
        np.array([7]), np.array([3]), np.array([10.0]), np.array([1.8]), np.array([20.0]),
        np.array([1]), 4, one, np.array([0, 1], dtype=np.int64), LATERAL_SPEED_WINDOW,
        ACCELERATION_WINDOW, FRAME_DT_S)
    assert lateral[0] == acceleration[0] == 0.0 and (found == -1).all()


@pytest.mark.parametrize("shuffled", [False, True])
def test_recent_rows_equal_the_numpy_path(shuffled):
    from predictors.intent import _recent_rows, _recent_rows_numpy
    from predictors.messages import Track

    rng = np.random.default_rng(3)
    lanes = LaneLayout.uniform(4, 4.0)
    tracks = []
    for track_id in rng.permutation(np.arange(1, 41)):  # in no particular order
        count = int(rng.integers(1, 31))
        end = 40 - int(rng.integers(0, 3))  # scans up to now (a few lost a scan or two)
        t = (end - count + 1 + np.arange(count)) * 0.1
        history = np.column_stack([t, rng.uniform(0, 300) + 25 * t,
                                   rng.uniform(-1.0, 17.0) + rng.normal(0, 0.3, count),
                                   rng.uniform(15, 30, count), rng.normal(0, 0.5, count)])
        if shuffled and count > 3 and rng.random() < 0.3:
            history = history[rng.permutation(count)]  # the numpy path sorts these
        tracks.append(Track(int(track_id), history[-1, 1:], np.eye(4), history))
    ids = np.sort(rng.choice([t.track_id for t in tracks], 25, replace=False))
    for window in (6, 20):
        fast = _recent_rows(tracks, lanes, ids, window)
        lookback = max(LATERAL_SPEED_WINDOW, ACCELERATION_WINDOW) - 1  # as _recent_rows's
        reference = _recent_rows_numpy(tracks, lanes, ids, window, lookback)
        for name in ("vehicle_id", "frame", "s_m", "d_m", "speed_mps", "lane_id"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(reference, name),
                                          err_msg=name)
        if window == 6:  # the SA-LSTM's window: rows older than its slopes' reach dropped
            assert len(fast) < sum(len(t.history) for t in tracks)


def test_online_features_take_other_integer_and_float_types():
    # a caller's RowArrays of int32 ids / float32 positions gets the same features as
    # the int64 / float64 table (the compiled lookups want those types)
    rng = np.random.default_rng(5)
    rows = _rows(rng, vehicles=10)
    lanes = LaneLayout.uniform(4, 3.7)
    at = np.arange(0, len(rows.s_m), 3, dtype=np.int32)
    narrow = RowArrays(rows.vehicle_id.astype(np.int32), rows.frame.astype(np.int32),
                       rows.s_m, rows.d_m, rows.speed_mps, rows.lane_id.astype(np.int32))
    layout = FeatureLayout("front", (("f", ("lateral_offset_lanes", "gap_front_m")),))
    wide = row_features(rows, lanes, layouts=[layout], at=at.astype(np.int64))
    for name, values in row_features(narrow, lanes, layouts=[layout], at=at).items():
        np.testing.assert_array_equal(values, wide[name], err_msg=name)


def test_neighbours_of_lane_ids_off_the_layout_equal_the_numpy_lookups():
    # a caller's table may hold lane ids the layout does not (0, negative, beyond it):
    # the compiled search groups them as the numpy does
    rng = np.random.default_rng(8)
    rows = _rows(rng, vehicles=25)
    lane_id = rows.lane_id + rng.choice([0, 0, 0, -2, -5, 3], rows.lane_id.size)
    at = rng.integers(0, lane_id.size, 200).astype(np.int64)
    slots = np.arange(6, dtype=np.int64)
    _, _, found = slopes_and_neighbours_at(
        rows.vehicle_id, rows.frame, rows.s_m, rows.d_m, rows.speed_mps, lane_id, 4, at,
        slots, LATERAL_SPEED_WINDOW, ACCELERATION_WINDOW, FRAME_DT_S)
    np.testing.assert_array_equal(found, neighbour_row_matrix(
        rows.frame, lane_id, rows.s_m, 4, at, None, tuple(slots.tolist())))
    assert (found >= 0).any()
