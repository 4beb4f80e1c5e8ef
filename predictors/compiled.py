"""The per-row lookups of the online intent features as compiled loops (numba).

Every planner step the intent model needs the features of a few hundred window rows
(:func:`predictors.dataset.row_features` with ``at``): the rows' trailing slopes
(lateral speed, acceleration) and their neighbours at the same frame. With numpy that
is some 60 calls on arrays of a few hundred elements, whose overheads, not their
arithmetic, cost ~0.2 ms a step. :func:`slopes_and_neighbours_at` does the same in
one call, with the same bits: the slopes' sums in the same order as
:func:`predictors.dataset.trailing_slopes_at`, the neighbour search on the same float
keys, stable sort and binary searches as
:func:`predictors.features.neighbour_row_matrix` (both stay the reference;
tests/predictors/test_compiled.py holds the kernel to them).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba import types as nb


def _input(dtype: nb.Type, ndim: int) -> nb.Array:
    """A read-only array argument of any layout (a writable one passes as one)."""
    return nb.Array(dtype, ndim, "A", readonly=True)


_in_f8_1, _in_i8_1 = _input(nb.float64, 1), _input(nb.int64, 1)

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
    if n == 0:
        return lateral_speed, acceleration, neighbours
    # one sortable float key per row: (frame, lane) group first, then the position
    lane_slots = lane_count + 2  # room for lane 0 and lane_count + 1
    first_frame = frame.min()
    s_min = s_m.min()
    span = float(s_m.max() - s_min) + 1.0
    group = (frame - first_frame) * lane_slots + lane_id
    key = group.astype(np.float64) * span + (s_m - s_min)
    order = np.argsort(key, kind="mergesort")  # stable, as numpy's "stable"
    sorted_key = key[order]
    for a in range(slots.size):
        slot = slots[a]
        step = _LANE_STEP_OF_PAIR[slot // 2]
        front = slot % 2 == 0
        for j in range(at.size):
            row = at[j]
            wanted = group[row] + step
            query = float(wanted) * span + (s_m[row] - s_min)
            if front:  # the first row after the query
                found = np.searchsorted(sorted_key, query, side="right")
            else:  # the last row before it
                found = np.searchsorted(sorted_key, query, side="left") - 1
            if 0 <= found < n and group[order[found]] == wanted:
                neighbours[a, j] = order[found]
    return lateral_speed, acceleration, neighbours
