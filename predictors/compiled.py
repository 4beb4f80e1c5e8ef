"""The per-row lookups of the online intent features as compiled loops (numba).

Every planner step the intent model needs the features of a few hundred window rows
(:func:`predictors.dataset.row_features` with ``at``): the rows' trailing slopes
(lateral speed, acceleration) and their neighbours at the same frame. With numpy that
is some 60 calls on arrays of a few hundred elements, whose overheads, not their
arithmetic, cost ~0.2 ms a step. :func:`slopes_and_neighbours_at` does the same in
one call, with the same bits: the slopes' sums in the same order as
:func:`predictors.dataset.trailing_slopes_at`, the neighbours found on the same float
keys as :func:`predictors.features.neighbour_row_matrix` (both stay the reference;
tests/predictors/test_compiled.py holds the kernel to them).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba import types as nb


def readonly_array(dtype: nb.Type, ndim: int) -> nb.Array:
    """A kernel's read-only array argument of any layout (a writable array passes as
    one): the numba type every compiled loop of the project declares its inputs with."""
    return nb.Array(dtype, ndim, "A", readonly=True)


_in_f8_1, _in_i8_1 = readonly_array(nb.float64, 1), readonly_array(nb.int64, 1)
_in_f8_2, _in_i8_2 = readonly_array(nb.float64, 2), readonly_array(nb.int64, 2)

# the own, left and right lane's id step of NEIGHBOUR_SLOTS' pairs (front, rear)
_LANE_STEP_OF_PAIR = (0, -1, 1)


@njit((_in_f8_1, _in_i8_1, _in_i8_1, nb.int64, nb.float64), cache=True)
def _trailing_slopes(values: np.ndarray, position: np.ndarray, at: np.ndarray, window: int,
                     dt_s: float) -> np.ndarray:
    """Least-squares slope of ``values`` over each row of ``at`` and up to ``window - 1``
    rows before it in its run (``position``: rows since the run began); 0 for a run's
    first row. trailing_slopes_at's closed forms and sums, term for term."""
    out = np.empty(at.size)
    for j in range(at.size):
        row = at[j]
        count = float(min(position[row] + 1, window))
        sx = -0.5 * count * (count - 1.0)
        sxx = (count - 1.0) * count * (2.0 * count - 1.0) / 6.0
        # the y sums from the newest row back, as numpy adds the (window, m) rows
        sy = values[row]
        sxy = 0.0 * values[row]
        for back in range(1, window):
            y = values[row - back] if position[row] >= back else 0.0
            sy += y
            sxy += back * y
        denominator = count * sxx - sx * sx
        if denominator > 0:
            out[j] = (count * -sxy - sx * sy) / denominator / dt_s
        else:
            out[j] = 0.0 / dt_s
    return out


@njit((_in_i8_1, _in_i8_1, _in_f8_1, _in_f8_1, _in_f8_1, _in_i8_1, nb.int64, _in_i8_1,
       _in_i8_1, nb.int64, nb.int64, nb.float64), cache=True)
def slopes_and_neighbours_at(vehicle_id: np.ndarray, frame: np.ndarray, s_m: np.ndarray,
                             d_m: np.ndarray, speed_mps: np.ndarray, lane_id: np.ndarray,
                             lane_count: int, at: np.ndarray, slots: np.ndarray,
                             lateral_speed_window: int, acceleration_window: int,
                             dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For rows sorted by (vehicle, frame) (:class:`predictors.dataset.RowArrays`'
    columns) and the (m,) rows ``at``: their lateral speeds and accelerations (the
    trailing slopes of d and of the speed over the windows given, within their runs of
    consecutive frames) and the (len(slots), m) rows of their neighbours in the
    NEIGHBOUR_SLOTS ``slots`` at the same frame (-1: none)."""
    n = vehicle_id.size
    position = np.zeros(n, dtype=np.int64)  # rows since the row's run began
    for row in range(1, n):
        if vehicle_id[row] == vehicle_id[row - 1] and frame[row] == frame[row - 1] + 1:
            position[row] = position[row - 1] + 1
    lateral_speed = _trailing_slopes(d_m, position, at, lateral_speed_window, dt_s)
    acceleration = _trailing_slopes(speed_mps, position, at, acceleration_window, dt_s)

    neighbours = np.full((slots.size, at.size), -1, dtype=np.int64)
    if n == 0 or slots.size == 0:
        return lateral_speed, acceleration, neighbours
    # one float key per row: (frame, lane) group first, then the position, as
    # neighbour_row_matrix sorts them; the rows bucketed by group (in row order) instead
    # of sorted, since a neighbour is in the group asked about: the nearest key above
    # (below) the query there is the row the sorted search finds, and on equal keys the
    # first (last) in row order, as its stable sort has them
    lane_slots = lane_count + 2  # room for lane 0 and lane_count + 1
    first_frame = frame.min()
    s_min = s_m.min()
    span = float(s_m.max() - s_min) + 1.0
    group = (frame - first_frame) * lane_slots + lane_id
    key = group.astype(np.float64) * span + (s_m - s_min)
    # bucket b holds group b + lowest (a lane id below 0 in a caller's table: groups below 0)
    lowest = min(group.min(), 0)
    groups = group.max() - lowest + 1
    start = np.zeros(groups + 1, dtype=np.int64)
    for row in range(n):
        start[group[row] - lowest + 1] += 1
    for g in range(groups):
        start[g + 1] += start[g]
    members = np.empty(n, dtype=np.int64)
    filled = start[:-1].copy()
    for row in range(n):
        members[filled[group[row] - lowest]] = row
        filled[group[row] - lowest] += 1
    for a in range(slots.size):
        slot = slots[a]
        step = _LANE_STEP_OF_PAIR[slot // 2]
        front = slot % 2 == 0
        for j in range(at.size):
            row = at[j]
            wanted = group[row] + step
            bucket = wanted - lowest
            if bucket < 0 or bucket >= groups:
                continue
            query = float(wanted) * span + (s_m[row] - s_min)
            found = -1
            best = np.inf if front else -np.inf
            for index in range(start[bucket], start[bucket + 1]):
                member = members[index]
                other = key[member]
                # front: the first row after the query; rear: the last row before it
                closer = query < other < best if front else best <= other < query
                if closer:
                    found, best = member, other
            neighbours[a, j] = found
    return lateral_speed, acceleration, neighbours


@njit((_in_f8_2, _in_i8_1, _in_i8_1, nb.int64, nb.int64, _in_f8_1, nb.float64),
      cache=True)
def recent_rows(history: np.ndarray, vehicle_id: np.ndarray, ids: np.ndarray, window: int,
                lookback: int, boundaries_m: np.ndarray, frame_rate_hz: float
                ) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                           np.ndarray]:
    """predictors.intent._recent_rows on the stacked (n, 5) TRACK_HISTORY rows of tracks
    sorted by id (``vehicle_id`` (n,) each row's): (in order, then RowArrays' columns of
    the rows from ``lookback`` rows before the oldest of the last ``window`` rows of
    each of ``ids`` on: vehicle id, frame, s, d, speed, lane id). ``in order`` is False
    (and the rest empty) when the frames are out of order or repeat within a track:
    the numpy path sorts those."""
    n = vehicle_id.size
    frame = np.empty(n, dtype=np.int64)
    for row in range(n):
        frame[row] = np.int64(np.rint(history[row, 0] * frame_rate_hz))
    for row in range(1, n):
        if vehicle_id[row] < vehicle_id[row - 1] or (vehicle_id[row] == vehicle_id[row - 1]
                                                     and frame[row] <= frame[row - 1]):
            empty_i, empty_f = np.empty(0, dtype=np.int64), np.empty(0)
            return False, empty_i, empty_i, empty_f, empty_f, empty_f, empty_i
    # the oldest window row of each asked vehicle (its first row if it has fewer)
    oldest_frame = np.iinfo(np.int64).max
    for vehicle in ids:
        first = np.searchsorted(vehicle_id, vehicle, side="left")
        last = np.searchsorted(vehicle_id, vehicle, side="right") - 1
        if last < first:
            continue  # not in the table (the model asks only about tracks it was given)
        oldest_frame = min(oldest_frame, frame[max(last - (window - 1), first)])
    threshold = oldest_frame - lookback
    kept = 0
    for row in range(n):
        kept += frame[row] >= threshold
    out_id = np.empty(kept, dtype=np.int64)
    out_frame = np.empty(kept, dtype=np.int64)
    s = np.empty(kept)
    d = np.empty(kept)
    speed = np.empty(kept)
    lane = np.empty(kept, dtype=np.int64)
    lane_count = boundaries_m.size - 1
    j = 0
    for row in range(n):
        if frame[row] >= threshold:
            out_id[j] = vehicle_id[row]
            out_frame[j] = frame[row]
            s[j] = history[row, 1]
            d[j] = history[row, 2]
            # the speed's magnitude, as the recordings' (rows_from_tracks)
            speed[j] = np.hypot(history[row, 3], history[row, 4])
            # LaneLayout.lane_at: off the road clips to the outermost lane
            under = np.searchsorted(boundaries_m, d[j], side="right")
            lane[j] = min(max(under, 1), lane_count)
            j += 1
    return True, out_id, out_frame, s, d, speed, lane


@njit((_in_f8_1, _in_f8_1, _in_f8_1, _in_i8_1, _in_i8_1, _in_i8_2, _in_i8_1,
       _in_f8_1, _in_f8_1, nb.float64, nb.float64, nb.float64), cache=True)
def row_quantities_at(s_m: np.ndarray, d_m: np.ndarray, speed_mps: np.ndarray,
                      lane_id: np.ndarray, at: np.ndarray, neighbours: np.ndarray,
                      slot_side: np.ndarray, lane_centres_m: np.ndarray,
                      lane_widths_m: np.ndarray, no_vehicle_gap_m: float, neutral_gap_m: float,
                      no_lane_gap_m: float) -> tuple[np.ndarray, ...]:
    """The per-row quantities of :func:`predictors.dataset.row_features` at the rows
    ``at`` (m,), with their (slots, m) ``neighbours`` (-1: none) in slots on
    ``slot_side`` (slots,) (-1 left, 0 own lane, 1 right) and the lanes' (lane_count,)
    centres and widths: s, d, speed, lane (clipped onto the road), lane width,
    offset from the lane centre, left / right lane exists; per slot the neighbour's
    presence, presence within no_vehicle_gap_m, gap (capped; no_lane_gap_m towards no
    lane), gap or neutral_gap_m, relative speed (0 without one) and speed (-1 rows read
    row 0). The same arithmetic as its numpy."""
    m = at.size
    slots = slot_side.size
    lane_count = lane_centres_m.size
    s, d, speed, width, offset = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    lane = np.empty(m, dtype=np.int64)
    has_left = np.empty(m, dtype=np.bool_)
    has_right = np.empty(m, dtype=np.bool_)
    present = np.empty((slots, m), dtype=np.bool_)
    within = np.empty((slots, m), dtype=np.bool_)
    gap, neutral_gap = np.empty((slots, m)), np.empty((slots, m))
    rel_speed, neighbour_speed = np.empty((slots, m)), np.empty((slots, m))
    for j in range(m):
        row = at[j]
        s[j], d[j], speed[j] = s_m[row], d_m[row], speed_mps[row]
        lane[j] = min(max(lane_id[row], 1), lane_count)
        width[j] = lane_widths_m[lane[j] - 1]
        offset[j] = d[j] - lane_centres_m[lane[j] - 1]
        has_left[j] = lane[j] > 1
        has_right[j] = lane[j] < lane_count
        for k in range(slots):
            other = neighbours[k, j]
            safe = max(other, 0)
            raw_gap = abs(s_m[safe] - s[j])
            present[k, j] = other >= 0
            within[k, j] = present[k, j] and raw_gap < no_vehicle_gap_m
            gap[k, j] = min(raw_gap if present[k, j] else no_vehicle_gap_m, no_vehicle_gap_m)
            neutral_gap[k, j] = raw_gap if within[k, j] else neutral_gap_m
            lane_exists = (has_left[j] if slot_side[k] < 0 else
                           has_right[j] if slot_side[k] > 0 else True)
            if not lane_exists:
                gap[k, j] = no_lane_gap_m
                neutral_gap[k, j] = no_lane_gap_m
            neighbour_speed[k, j] = speed_mps[safe]
            rel_speed[k, j] = neighbour_speed[k, j] - speed[j] if present[k, j] else 0.0
    return (s, d, speed, lane, width, offset, has_left, has_right, present, within, gap,
            neutral_gap, rel_speed, neighbour_speed)
