"""Per-frame features of every vehicle: the paper's a-l (section III.B) and the
neighbour set E, P, PL, PR, FL, FR that the DSA-DLC factors (eq. 3-6) use.

Neighbours are found for all rows at once by sorting the table on
(frame, lane, s) and binary-searching each vehicle's position in its own and
the adjacent lanes: no per-row Python loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from predictors.data.schema import Trajectories
from predictors.labelling import LabellingSettings, Labels, lateral_kinematics

EGO_FEATURES: tuple[str, ...] = (
    "acceleration_mps2",        # a) vehicle acceleration
    "heading_rad",              # b) heading relative to the road (+ = to the right)
    "lateral_offset_m",         # c) lateral position relative to the lane centre (+ = right)
    "longitudinal_position_m",  # d) longitudinal position along the road section
)
NEIGHBOUR_FEATURES: tuple[str, ...] = (
    "left_lane_exists",   # e) 1 if there is a lane to the left, else 0
    "right_lane_exists",  # f) 1 if there is a lane to the right, else 0
    "gap_left_front_m",   # g) longitudinal distance to the left-front vehicle
    "gap_front_m",        # h) ... to the vehicle in front
    "gap_right_front_m",  # i) ... to the right-front vehicle
    "gap_left_rear_m",    # j) ... to the left-rear vehicle
    "gap_rear_m",         # k) ... to the rear vehicle
    "gap_right_rear_m",   # l) ... to the right-rear vehicle
)
PAPER_FEATURES: tuple[str, ...] = EGO_FEATURES + NEIGHBOUR_FEATURES
"""Features a-l in the paper's order."""

EXTRA_FEATURES: tuple[str, ...] = (
    "speed_mps",
    "lateral_speed_mps",
    "lane_width_m",
    "lateral_offset_lanes",  # lateral_offset_m / lane width: transfers across lane widths
    "front_speed_mps",
    "rear_speed_mps",
    "left_front_speed_mps",
    "right_front_speed_mps",
    "left_rear_speed_mps",
    "right_rear_speed_mps",
)
"""Further per-frame quantities the models and the DSA-DLC factors draw on."""

NO_VEHICLE_GAP_M = 100.0  # [m]
"""Gap reported when there is no vehicle within this distance (or at all) in
that direction; gaps are capped here, so a far vehicle and none look alike."""
NO_LANE_GAP_M = 0.0  # [m]
"""Gap reported towards a lane that does not exist: no room at all."""

NEIGHBOUR_SLOTS: tuple[str, ...] = (
    "front", "rear", "left_front", "left_rear", "right_front", "right_rear",
)
"""The paper's P, F(rear), PL, FL, PR, FR, in this order in :class:`Neighbours`."""


@dataclass(frozen=True)
class Neighbours:
    """For every table row, the row of each neighbour at the same frame, -1 if none.

    rows: dict slot name (NEIGHBOUR_SLOTS) -> (n_rows,) int64 row indices.
    """

    rows: dict[str, np.ndarray]

    def ids(self, table: pd.DataFrame, slot: str) -> np.ndarray:
        """Vehicle ids of a slot's neighbours, 0 where there is none (NGSIM convention)."""
        rows = self.rows[slot]
        vehicle = table["vehicle_id"].to_numpy()
        return np.where(rows >= 0, vehicle[np.maximum(rows, 0)], 0)


def find_neighbours(trajectories: Trajectories) -> Neighbours:
    table = trajectories.table
    return Neighbours(neighbour_rows_of(
        table["frame"].to_numpy(dtype=np.int64), table["lane_id"].to_numpy(dtype=np.int64),
        table["s_m"].to_numpy(dtype=float), trajectories.lanes.lane_count))


def neighbour_rows_of(
    frame: np.ndarray, lane: np.ndarray, s: np.ndarray, lane_count: int,
    at: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """For rows given as (n,) frame, lane id and s arrays: the row of each
    NEIGHBOUR_SLOTS neighbour at the same frame, -1 if none; with ``at`` ((m,)
    row indices), of those rows only (among all n rows)."""
    return dict(zip(NEIGHBOUR_SLOTS, neighbour_row_matrix(frame, lane, s, lane_count, at),
                    strict=True))


def neighbour_row_matrix(
    frame: np.ndarray, lane: np.ndarray, s: np.ndarray, lane_count: int,
    at: np.ndarray | None = None, visible: np.ndarray | None = None,
    slots: Sequence[int] | None = None,
) -> np.ndarray:
    """:func:`neighbour_rows_of` as one (len(NEIGHBOUR_SLOTS), m) int64 matrix, rows
    in NEIGHBOUR_SLOTS order (m = n without ``at``): all slots in one search.
    With ``visible`` ((n,) bool), only those rows can be neighbours (the others are
    still asked about): neighbours missed by a sensor, or left out of a recording.
    With ``slots`` (indices into NEIGHBOUR_SLOTS), only those rows of the matrix, in
    that order: the same searches, for the slots asked for only."""
    lane_slots = lane_count + 2  # room for lane 0 and lane_count + 1
    group = (frame - frame.min()) * lane_slots + lane
    offset = s - s.min()
    span = float(s.max() - s.min()) + 1.0
    # One sortable float key per row: group first, then position inside the group.
    key = group.astype(float) * span + offset
    if visible is None:
        order = np.argsort(key, kind="stable")
    else:
        candidates = np.flatnonzero(visible)
        order = candidates[np.argsort(key[candidates], kind="stable")]
    sorted_key, sorted_group = key[order], group[order]
    if at is not None:
        group, offset = group[at], offset[at]
    if slots is not None and tuple(slots) != _ALL_SLOTS:
        # Slot k is lane step k // 2, front (the first vehicle ahead) for even k.
        wanted = np.asarray(slots, dtype=np.int64)
        target = group[None, :] + _LANE_STEPS[wanted // 2, None]
        query = target.astype(float) * span + offset
        position = np.empty(target.shape, dtype=np.int64)
        front = wanted % 2 == 0
        if front.any():
            position[front] = np.searchsorted(sorted_key, query[front], side="right")
        if not front.all():
            position[~front] = np.searchsorted(sorted_key, query[~front], side="left") - 1
        return _row_in_group(position, order, sorted_group, target)
    # Own, left and right lane; each gives NEIGHBOUR_SLOTS' front then rear.
    target = group[None, :] + _LANE_STEPS[:, None]
    query = (target.astype(float) * span + offset).ravel()
    ahead = np.searchsorted(sorted_key, query, side="right").reshape(target.shape)
    behind = np.searchsorted(sorted_key, query, side="left").reshape(target.shape) - 1
    position = np.stack([ahead, behind], axis=1).reshape(2 * target.shape[0], -1)
    return _row_in_group(position, order, sorted_group, np.repeat(target, 2, axis=0))


_ALL_SLOTS = tuple(range(len(NEIGHBOUR_SLOTS)))

_LANE_STEPS = np.array([0, -1, 1])
"""Lane id steps of the own, left and right lane, the order of NEIGHBOUR_SLOTS' pairs."""


def _row_in_group(
    position: np.ndarray, order: np.ndarray, sorted_group: np.ndarray, wanted: np.ndarray
) -> np.ndarray:
    if order.size == 0:  # nothing visible: no neighbours at all
        return np.full(position.shape, -1, dtype=np.int64)
    valid = (position >= 0) & (position < order.size)
    clipped = np.minimum(np.maximum(position, 0), order.size - 1)  # np.clip costs ~10 us more
    valid &= sorted_group[clipped] == wanted
    return np.where(valid, order[clipped], -1)


def compute_features(
    trajectories: Trajectories,
    labels: Labels | None = None,
    neighbours: Neighbours | None = None,
    settings: LabellingSettings | None = None,
) -> pd.DataFrame:
    """One row per table row: PAPER_FEATURES then EXTRA_FEATURES.

    The heading comes from ``labels`` when given (so features and labels use
    the same smoothing), otherwise it is computed with ``settings``.
    """
    table = trajectories.table
    lanes = trajectories.lanes
    neighbours = neighbours or find_neighbours(trajectories)
    if labels is not None:
        lateral_speed, heading = labels.lateral_speed_mps, labels.heading_rad
    else:
        lateral_speed, heading = lateral_kinematics(trajectories, settings or LabellingSettings())
    lane = table["lane_id"].to_numpy()
    s = table["s_m"].to_numpy()
    speed = table["speed_mps"].to_numpy()
    offset = table["d_m"].to_numpy() - lanes.lane_center_m(lane)
    width = lanes.lane_width_m(lane)
    has_left = lanes.has_left(lane)
    has_right = lanes.has_right(lane)

    columns: dict[str, np.ndarray] = {
        "acceleration_mps2": table["acceleration_mps2"].to_numpy(),
        "heading_rad": heading,
        "lateral_offset_m": offset,
        "longitudinal_position_m": s,
        "left_lane_exists": has_left.astype(float),
        "right_lane_exists": has_right.astype(float),
    }
    lane_exists = {"left_": has_left, "": np.ones(lane.size, dtype=bool), "right_": has_right}
    for prefix in ("left_", "", "right_"):
        for side in ("front", "rear"):
            other = neighbours.rows[prefix + side]
            present = other >= 0
            gap = np.full(lane.size, NO_VEHICLE_GAP_M)
            gap[present] = np.abs(s[other[present]] - s[present])
            gap = np.minimum(gap, NO_VEHICLE_GAP_M)
            columns[f"gap_{prefix}{side}_m"] = np.where(lane_exists[prefix], gap, NO_LANE_GAP_M)
            # With no such vehicle, the neighbour 'drives' at our speed: no relative motion.
            columns[f"{prefix}{side}_speed_mps"] = np.where(
                present, speed[np.maximum(other, 0)], speed
            )
    columns["speed_mps"] = speed
    columns["lateral_speed_mps"] = lateral_speed
    columns["lane_width_m"] = width
    columns["lateral_offset_lanes"] = offset / width
    return pd.DataFrame({name: columns[name] for name in PAPER_FEATURES + EXTRA_FEATURES})
