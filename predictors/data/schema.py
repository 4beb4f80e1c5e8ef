"""The one in-memory trajectory table every source is read into.

A :class:`Trajectories` holds a pandas DataFrame with one row per vehicle per
frame, SI units, 10 Hz, sorted by (vehicle_id, frame), plus the road's
:class:`~predictors.road.LaneLayout`. Column names carry their units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from predictors.road import LaneLayout

FRAME_RATE_HZ = 10.0  # [Hz] NGSIM's sampling rate, and the project's
FRAME_DT_S = 1.0 / FRAME_RATE_HZ  # [s]

TRAJECTORY_COLUMNS: dict[str, str] = {
    "vehicle_id": "int64",
    "frame": "int64",
    "time_s": "float64",
    "s_m": "float64",  # longitudinal position along the driving direction
    "d_m": "float64",  # lateral position from the left road edge, growing to the right
    "speed_mps": "float64",
    "acceleration_mps2": "float64",
    "lane_id": "int64",  # 1 = leftmost lane
    "length_m": "float64",
    "width_m": "float64",
    "vehicle_class": "int64",  # NGSIM v_Class: 1 motorcycle, 2 car, 3 truck
}
"""Required columns and their dtypes."""

OPTIONAL_COLUMNS: dict[str, str] = {
    "preceding_id": "int64",  # 0 = no vehicle ahead in the lane (NGSIM convention)
    "following_id": "int64",
    "driver_style": "object",  # "idm", "aggressive", "defensive", ... ("" = unknown)
}
"""Columns a source may carry; filled with their 'unknown' value when absent."""

OPTIONAL_DEFAULTS: dict[str, object] = {"preceding_id": 0, "following_id": 0, "driver_style": ""}


@dataclass(frozen=True)
class Trajectories:
    """Vehicle trajectories of one road section.

    table: one row per (vehicle_id, frame), sorted by vehicle then frame, with
        TRAJECTORY_COLUMNS and OPTIONAL_COLUMNS. Its index is 0..n-1, so row
        positions can be used as indices into feature and label arrays.
    lanes: the lane layout the lateral positions and lane ids refer to.
    """

    table: pd.DataFrame
    lanes: LaneLayout

    def __post_init__(self) -> None:
        validate_table(self.table)

    @property
    def vehicle_count(self) -> int:
        return int(self.table["vehicle_id"].nunique())

    @property
    def frame_count(self) -> int:
        return int(self.table["frame"].nunique())

    def __len__(self) -> int:
        return len(self.table)

    def select_vehicles(self, vehicle_ids: np.ndarray) -> pd.DataFrame:
        """Rows of the given vehicles (a view-free copy, index preserved)."""
        return self.table[self.table["vehicle_id"].isin(vehicle_ids)]


def make_trajectories(table: pd.DataFrame, lanes: LaneLayout) -> Trajectories:
    """Normalise a table into the canonical form: fill optional columns, cast
    dtypes, sort by (vehicle_id, frame), drop duplicated (vehicle, frame) rows,
    reset the index."""
    missing = [c for c in TRAJECTORY_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"trajectory table is missing column(s) {missing}")
    table = table.copy()
    for column, default in OPTIONAL_DEFAULTS.items():
        if column not in table.columns:
            table[column] = default
    for column, dtype in {**TRAJECTORY_COLUMNS, **OPTIONAL_COLUMNS}.items():
        if dtype == "object":
            table[column] = table[column].fillna("").astype(str)
        else:
            _check_no_nan(table, column)
            table[column] = table[column].astype(dtype)
    table = table[list(TRAJECTORY_COLUMNS) + list(OPTIONAL_COLUMNS)]
    table = table.sort_values(["vehicle_id", "frame"], kind="stable")
    table = table.drop_duplicates(["vehicle_id", "frame"], keep="first")
    return Trajectories(table.reset_index(drop=True), lanes)


def _check_no_nan(table: pd.DataFrame, column: str) -> None:
    values = pd.to_numeric(table[column], errors="coerce")
    bad = ~np.isfinite(values.to_numpy(dtype=float))
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"column {column!r} has {int(bad.sum())} missing, non-numeric or infinite "
            f"value(s), first at data row {first + 1}"
        )


def validate_table(table: pd.DataFrame) -> None:
    """Raise ValueError when ``table`` is not in the canonical form."""
    expected = list(TRAJECTORY_COLUMNS) + list(OPTIONAL_COLUMNS)
    if list(table.columns) != expected:
        raise ValueError(
            f"trajectory table columns must be {expected}, got {list(table.columns)}; "
            "build it with make_trajectories()"
        )
    if len(table) == 0:
        raise ValueError("trajectory table is empty")
    if not isinstance(table.index, pd.RangeIndex) or table.index.start != 0:
        raise ValueError("trajectory table index must be 0..n-1; build it with make_trajectories()")
    vehicle = table["vehicle_id"].to_numpy()
    frame = table["frame"].to_numpy()
    ordered = (np.diff(vehicle) > 0) | ((np.diff(vehicle) == 0) & (np.diff(frame) > 0))
    if not ordered.all():
        raise ValueError("trajectory table must be sorted by (vehicle_id, frame) without "
                         "duplicates; build it with make_trajectories()")


def estimate_lane_layout(lane_id: np.ndarray, d_m: np.ndarray) -> LaneLayout:
    """Lane boundaries from where vehicles drive: lane centres are the median
    lateral positions of lanes 1..k (the longest run of consecutive ids from 1),
    boundaries lie midway between neighbouring centres."""
    present = set(np.unique(lane_id).tolist())
    if 1 not in present:
        raise ValueError(f"cannot infer the lane layout: no vehicle in lane 1 (lanes seen: "
                         f"{sorted(present)})")
    lane_count = 1
    while lane_count + 1 in present:
        lane_count += 1
    centres = np.array([np.median(d_m[lane_id == k]) for k in range(1, lane_count + 1)])
    if lane_count == 1:
        half = 0.5 * float(np.clip(2 * np.abs(centres[0]), 2.5, 6.0))
        return LaneLayout((float(centres[0] - half), float(centres[0] + half)))
    if np.any(np.diff(centres) <= 0):
        raise ValueError(f"cannot infer the lane layout: lane centres {centres.round(2)} m do "
                         "not increase from lane 1 (leftmost) to the right")
    inner = 0.5 * (centres[1:] + centres[:-1])
    left = centres[0] - (inner[0] - centres[0])
    right = centres[-1] + (centres[-1] - inner[-1])
    # Drivers do not hold the lane centre: on US-101 the midpoints of the median
    # positions miss the lines by up to 0.4 m (a tenth of a lane of lateral offset on
    # every row of that lane). Where a midpoint puts rows on the wrong side of the
    # line that the lane ids draw, the line is the split that best separates them.
    moved = np.zeros(inner.size, dtype=bool)
    for k in range(lane_count - 1):
        split, errors_at = _best_split(d_m[lane_id == k + 1], d_m[lane_id == k + 2])
        if errors_at(inner[k]) > errors_at(split) and centres[k] < split < centres[k + 1]:
            inner[k], moved[k] = split, True
    if np.any(np.diff(inner) <= 0):
        inner, moved = 0.5 * (centres[1:] + centres[:-1]), np.zeros(inner.size, dtype=bool)
    if moved[0]:
        left = inner[0] - (inner[1] - inner[0] if lane_count > 2 else 2 * (inner[0] - centres[0]))
    if moved[-1]:
        right = inner[-1] + (inner[-1] - inner[-2] if lane_count > 2
                             else 2 * (centres[-1] - inner[-1]))
    return LaneLayout(tuple(float(x) for x in np.concatenate([[left], inner, [right]])))


def _best_split(left: np.ndarray, right: np.ndarray) -> tuple[float, Any]:
    """The threshold with the fewest rows of ``left`` above it plus rows of ``right``
    below it (the middle of the widest such gap between sorted positions), and the
    function counting those rows for any threshold."""
    values = np.concatenate([left, right])
    order = np.argsort(values, kind="stable")
    is_right = np.concatenate([np.zeros(left.size), np.ones(right.size)])[order]
    sorted_values = values[order]
    # A split after sorted position i: left rows above it + right rows up to it.
    errors = (np.cumsum(is_right) + left.size - np.cumsum(1.0 - is_right))[:-1]
    best = np.flatnonzero(errors == errors.min())
    gaps = sorted_values[best + 1] - sorted_values[best]
    i = best[int(np.argmax(gaps))]

    def errors_at(threshold: float) -> int:
        return int((left > threshold).sum() + (right < threshold).sum())

    return float(0.5 * (sorted_values[i] + sorted_values[i + 1])), errors_at
