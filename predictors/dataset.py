"""Per-row model features with named layouts, track segments as tensors, normalisation.

One numpy code path computes every per-row quantity the intent models use,
both from a recorded :class:`~predictors.data.schema.Trajectories` table
(training, evaluation) and from the tracker's histories (the planner at run
time), so that the features a model sees online are the ones it was trained
on. All kinematics are causal: a row's lateral speed, heading and
acceleration come from that row and the ones before it (trailing
least-squares slopes), never from later frames.

A :class:`FeatureLayout` names the columns of a model's input, grouped by
role (``ego`` / ``neighbour`` for the LSTMs, ``factors`` / ``own_dop`` /
``neighbour_dop`` for DSA-DLC); :data:`LAYOUTS` holds the available ones.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from predictors.compiled import row_quantities_at, slopes_and_neighbours_at
from predictors.data.schema import FRAME_DT_S, FRAME_RATE_HZ, Trajectories
from predictors.features import (
    EGO_FEATURES,
    NEIGHBOUR_FEATURES,
    NEIGHBOUR_SLOTS,
    NO_LANE_GAP_M,
    NO_VEHICLE_GAP_M,
    neighbour_row_matrix,
    neighbour_rows_of,
)
from predictors.labelling import Labels, Runs, find_runs_of, make_segments
from predictors.messages import INTENT_LABELS, Track
from predictors.road import LaneLayout

LATERAL_SPEED_WINDOW = 10  # [frames] 1 s: trailing slope of d; shorter is too noisy at 0.3 m noise
ACCELERATION_WINDOW = 5  # [frames] 0.5 s: trailing slope of the speed
MAX_HEADWAY_S = 10.0  # [s] time headway reported with no vehicle ahead (and its cap)
DEFAULT_TIME_HEADWAY_S = 1.5  # [s] t_h of the DSA-DLC tolerance factor (eq. 5)
HEADING_SPEED_FLOOR_MPS = 5.0  # [m/s] speed under atan2 of the heading feature
"""Near standstill the heading atan2(lateral speed, speed) turns position noise
into large angles (60 % of calm keep rows of slow NGSIM traffic flagged as lane
changes); under this speed it is the lateral speed over 5 m/s, i.e. bounded by
the lateral speed. Highway lane changes (speed >> 5 m/s) are unchanged."""

STYLE_TARGETS: dict[str, float] = {"aggressive": 1.0, "idm": 0.5, "defensive": 0.0}
"""Recorded driver_style -> aggressiveness target of DSA-DLC's style head; any
other value (NGSIM: unknown) is masked out of the style loss."""

_SLOT_FEATURE_PREFIX = {slot: slot + "_" for slot in NEIGHBOUR_SLOTS}

GAP_FEATURES: tuple[str, ...] = tuple(f"gap_{slot}_m" for slot in (
    "left_front", "front", "right_front", "left_rear", "rear", "right_rear"))
RELATIVE_SPEED_FEATURES: tuple[str, ...] = tuple(f"rel_speed_{slot}_mps" for slot in (
    "left_front", "front", "right_front", "left_rear", "rear", "right_rear"))
"""Neighbour speed minus own speed [m/s], 0 with no neighbour in the slot."""
PRESENCE_FEATURES: tuple[str, ...] = tuple(f"present_{slot}" for slot in (
    "left_front", "front", "right_front", "left_rear", "rear", "right_rear"))
"""1 if a vehicle is within NO_VEHICLE_GAP_M in that slot (and its lane exists), else 0."""
NEUTRAL_GAP_FEATURES: tuple[str, ...] = tuple(f"gap_or_neutral_{slot}_m" for slot in (
    "left_front", "front", "right_front", "left_rear", "rear", "right_rear"))
"""The gap where a vehicle is present, NEUTRAL_GAP_M where none is (its presence flag
says which), NO_LANE_GAP_M towards a missing lane."""
NEUTRAL_GAP_M = 50.0  # [m]
"""Gap fed for an absent neighbour in the presence layouts: the middle of the
0..NO_VEHICLE_GAP_M range, neither tight nor open, so that "no vehicle seen" reads
as "unknown" (its flag) rather than as the widest gap there is. On a road where
the sensor or the recording misses vehicles, an empty slot says nothing about
the room there; in highway-env it meant room, and MOBIL took it."""

FACTOR_FEATURES: tuple[str, ...] = (
    "factor_vE_minus_vP",     # v_E - v_P
    "factor_vPL_minus_vP",    # v_PL - v_P
    "factor_vPR_minus_vP",    # v_PR - v_P
    "factor_dPL_minus_dP",    # d_PL - d_P
    "factor_dPR_minus_dP",    # d_PR - d_P
    "factor_dFL",             # d_FL
    "factor_dFR",             # d_FR
    "factor_vE_minus_vFL",    # v_E - v_FL
    "factor_vE_minus_vFR",    # v_E - v_FR
    "factor_dP_minus_vE_th",  # d_P - v_E * t_h
)
"""The ten traffic factors of the paper's eq. 6 (P = front, PL / PR = left /
right front, FL / FR = left / right rear)."""

OWN_DOP_FEATURES: tuple[str, ...] = (
    "speed_mps", "acceleration_mps2", "lateral_speed_mps", "heading_rad",
    "lateral_offset_lanes", "headway_s",
)
"""Channels of a vehicle's own driving operation picture (DOP), one column per frame."""
NEIGHBOUR_DOP_FEATURES: tuple[str, ...] = tuple(
    f"{kind}_{slot}" for slot in ("left_front", "front", "right_front",
                                  "left_rear", "rear", "right_rear")
    for kind in ("gap_m", "rel_speed_mps", "acceleration_mps2", "lateral_speed_mps")
)
"""Channels of the neighbours' DOP: per slot its gap, relative speed, and the
neighbour's own acceleration and lateral speed."""


@dataclass(frozen=True)
class FeatureLayout:
    """Named input columns of a model, grouped by role.

    groups: (group name, feature names) pairs in input order; the model input
        is the concatenation of the groups' columns.
    """

    name: str
    groups: tuple[tuple[str, tuple[str, ...]], ...]

    @functools.cached_property
    def features(self) -> tuple[str, ...]:
        # cached: the planner's intent model reads it every 0.1 s (frozen: it cannot move)
        return tuple(f for _, names in self.groups for f in names)

    def group(self, name: str) -> tuple[str, ...]:
        for group, names in self.groups:
            if group == name:
                return names
        raise KeyError(f"layout {self.name!r} has no group {name!r}; groups: "
                       f"{[g for g, _ in self.groups]}")

    def group_slice(self, name: str) -> slice:
        start = 0
        for group, names in self.groups:
            if group == name:
                return slice(start, start + len(names))
            start += len(names)
        raise KeyError(f"layout {self.name!r} has no group {name!r}")

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "groups": [[g, list(names)] for g, names in self.groups]}

    @classmethod
    def from_dict(cls, values: dict[str, object]) -> FeatureLayout:
        groups = values["groups"]
        assert isinstance(groups, list)
        return cls(str(values["name"]), tuple((str(g), tuple(str(n) for n in names))
                                              for g, names in groups))


LANE_RELATIVE_EGO: tuple[str, ...] = (
    "lateral_offset_lanes", "heading_rad", "lateral_speed_mps", "acceleration_mps2", "speed_mps",
)
LANE_RELATIVE_NEIGHBOUR: tuple[str, ...] = (
    ("left_lane_exists", "right_lane_exists") + GAP_FEATURES + RELATIVE_SPEED_FEATURES
)

PRESENCE_NEIGHBOUR: tuple[str, ...] = (
    ("left_lane_exists", "right_lane_exists") + PRESENCE_FEATURES + NEUTRAL_GAP_FEATURES
    + RELATIVE_SPEED_FEATURES
)
EGO_FRONT_NEIGHBOUR: tuple[str, ...] = (
    "present_front", "gap_or_neutral_front_m", "rel_speed_front_mps")

LAYOUTS: dict[str, FeatureLayout] = {
    # The paper's a-l exactly (d = longitudinal position along the section).
    "paper": FeatureLayout("paper", (("ego", EGO_FEATURES), ("neighbour", NEIGHBOUR_FEATURES))),
    # Shipped: positions relative to lane geometry, no road-specific position,
    # relative speeds of the neighbours (what MOBIL-like decisions depend on).
    "lane_relative": FeatureLayout("lane_relative", (
        ("ego", LANE_RELATIVE_EGO), ("neighbour", LANE_RELATIVE_NEIGHBOUR))),
    # lane_relative with an explicit absent-neighbour encoding: a presence flag
    # per slot and a neutral gap where the slot is empty.
    "presence": FeatureLayout("presence", (
        ("ego", LANE_RELATIVE_EGO), ("neighbour", PRESENCE_NEIGHBOUR))),
    # The ego's own kinematics plus only the leader (as a plain kinematic classifier).
    "ego_front": FeatureLayout("ego_front", (
        ("ego", LANE_RELATIVE_EGO), ("neighbour", EGO_FRONT_NEIGHBOUR))),
    # DSA-DLC: eq. 6 factors plus the two DOPs.
    "dsa_dlc": FeatureLayout("dsa_dlc", (
        ("factors", FACTOR_FEATURES), ("own_dop", OWN_DOP_FEATURES),
        ("neighbour_dop", NEIGHBOUR_DOP_FEATURES))),
}


def get_layout(name: str) -> FeatureLayout:
    if name not in LAYOUTS:
        raise ValueError(f"unknown feature layout {name!r}; known: {sorted(LAYOUTS)}")
    return LAYOUTS[name]


@dataclass(frozen=True)
class RowArrays:
    """The raw per-row state features are computed from, sorted by (vehicle, frame).

    All arrays have shape (n_rows,): vehicle_id, frame, s_m, d_m, speed_mps,
    lane_id (1 = leftmost).
    """

    vehicle_id: np.ndarray
    frame: np.ndarray
    s_m: np.ndarray
    d_m: np.ndarray
    speed_mps: np.ndarray
    lane_id: np.ndarray

    def __len__(self) -> int:
        return int(self.vehicle_id.size)


def rows_from_trajectories(trajectories: Trajectories) -> RowArrays:
    t = trajectories.table
    return RowArrays(t["vehicle_id"].to_numpy(np.int64), t["frame"].to_numpy(np.int64),
                     t["s_m"].to_numpy(float), t["d_m"].to_numpy(float),
                     t["speed_mps"].to_numpy(float), t["lane_id"].to_numpy(np.int64))


def rows_from_tracks(tracks: Sequence[Track], lanes: LaneLayout) -> RowArrays:
    """Rows of every track's history (TRACK_HISTORY: t, s, d, s_dot, d_dot),
    frames from the history times at 10 Hz, lanes from the lateral positions.

    The speed is the magnitude ``hypot(s_dot, d_dot)``, as the recordings' speed
    (NGSIM ``v_Vel``, highway-env ``vehicle.speed``): ``s_dot`` alone dips by
    ``1 - cos(heading)`` during a lane change, which the acceleration slope reads as
    braking."""
    return row_arrays_of(*history_rows(tracks), lanes)


def history_rows(tracks: Sequence[Track]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vehicle_id (n,), frame (n,), history (n, 5)) of every track's history rows,
    sorted by (vehicle, frame) without repeated frames: :func:`rows_from_tracks`
    before its per-row quantities (a caller may drop rows first)."""
    if not tracks:
        raise ValueError("rows_from_tracks needs at least one track")
    tracks = sorted(tracks, key=_track_id)  # stable: as the (id, frame) sort below
    histories = [np.asarray(t.history, dtype=float) for t in tracks]
    lengths = np.array([h.shape[0] for h in histories])
    stacked = np.concatenate(histories, axis=0)
    ids = np.repeat(np.array([t.track_id for t in tracks], dtype=np.int64), lengths)
    frame = np.rint(stacked[:, 0] * FRAME_RATE_HZ).astype(np.int64)
    step = np.diff(ids)
    if not ((step > 0) | ((step == 0) & (np.diff(frame) > 0))).all():
        # Histories out of order or with repeated frames (a tracker's are neither).
        order = np.lexsort((frame, ids))
        stacked, ids, frame = stacked[order], ids[order], frame[order]
        keep = np.ones(ids.size, dtype=bool)
        keep[1:] = (ids[1:] != ids[:-1]) | (frame[1:] != frame[:-1])
        stacked, ids, frame = stacked[keep], ids[keep], frame[keep]
    return ids, frame, stacked


def row_arrays_of(vehicle_id: np.ndarray, frame: np.ndarray, history: np.ndarray,
                  lanes: LaneLayout) -> RowArrays:
    """RowArrays of sorted history rows (:func:`history_rows`): speed and lane per row."""
    return RowArrays(vehicle_id, frame, history[:, 1], history[:, 2],
                     np.hypot(history[:, 3], history[:, 4]),
                     lanes.lane_at(history[:, 2]).astype(np.int64))


def _track_id(track: Track) -> int:
    return track.track_id


def trailing_slope(values: np.ndarray, runs: Runs, window: int, dt_s: float,
                   at: np.ndarray | None = None) -> np.ndarray:
    """Least-squares slope of ``values`` over each row and up to ``window - 1``
    rows before it in the same run [units / s]; 0 for a run's first row. With
    ``at`` ((m,) row indices), the slopes of those rows only.

    x is the row offset (0, -1, ...); the x sums have closed forms in the number
    of rows c, the y sums are accumulated from the newest row back, in the same
    order as a plain loop over the window (identical results)."""
    position = runs.position
    n = values.size
    if at is not None:
        position = position[at]
    count = np.minimum(position + 1, window).astype(float)
    sx = -0.5 * count * (count - 1.0)  # sum of -k for k < c
    sxx = (count - 1.0) * count * (2.0 * count - 1.0) / 6.0  # sum of k^2
    if at is not None and n:
        # (window, m): row k back of each asked row, 0 outside its run; a sum over
        # axis 0 adds the rows one after the other, the order of the loop below.
        back = np.arange(window)[:, None]
        inside = position >= back
        y = np.where(inside, values[np.where(inside, at - back, 0)], 0.0)
        sy = y.sum(axis=0)
        sxy = -(back * y).sum(axis=0)
    else:
        sy = np.zeros(n)
        sxy = np.zeros(n)
        shifted = np.empty(n)
        for k in range(min(window, n)):  # no row has n or more rows before it
            shifted[k:] = values[: n - k]
            shifted[:k] = 0.0
            y = np.where(position >= k, shifted, 0.0)  # the row k back, inside the run
            sy += y
            sxy -= k * y
    denominator = count * sxx - sx * sx
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (count * sxy - sx * sy) / denominator
    return np.where(denominator > 0, slope, 0.0) / dt_s


def trailing_slopes_at(series: Sequence[tuple[np.ndarray, int]], runs: Runs, dt_s: float,
                       at: np.ndarray) -> list[np.ndarray]:
    """:func:`trailing_slope` of several (values, window) pairs at the same rows ``at``:
    the same numbers (the same sums in the same order), the row offsets and the rows
    they read found once for all of them."""
    position = runs.position[at]
    reach = max(window for _, window in series)
    back = np.arange(reach)[:, None]
    inside = position >= back  # (reach, m): row k back of each asked row is in its run
    rows = np.where(inside, at - back, 0)
    out = []
    for values, window in series:
        if not values.size:
            out.append(trailing_slope(values, runs, window, dt_s, at))
            continue
        count = np.minimum(position + 1, window).astype(float)
        sx = -0.5 * count * (count - 1.0)
        sxx = (count - 1.0) * count * (2.0 * count - 1.0) / 6.0
        y = np.where(inside[:window], values[rows[:window]], 0.0)
        sy = y.sum(axis=0)
        sxy = -(back[:window] * y).sum(axis=0)
        denominator = count * sxx - sx * sx
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = (count * sxy - sx * sy) / denominator
        out.append(np.where(denominator > 0, slope, 0.0) / dt_s)
    return out


def neighbour_rows(rows: RowArrays, lane_count: int) -> dict[str, np.ndarray]:
    """Row of each NEIGHBOUR_SLOTS neighbour at the same frame, -1 if none
    (the search of :func:`predictors.features.find_neighbours`, on bare arrays)."""
    return neighbour_rows_of(rows.frame, rows.lane_id, rows.s_m, lane_count)


def row_features(
    rows: RowArrays, lanes: LaneLayout, time_headway_s: float = DEFAULT_TIME_HEADWAY_S,
    layouts: Sequence[FeatureLayout] | None = None, at: np.ndarray | None = None,
    visible: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Every named per-row quantity of every layout, (n_rows,) arrays; with
    ``layouts``, the DSA-DLC channels (neighbour DOPs, headway, eq. 6 factors)
    only when one of them asks for one (the planner calls this every 0.1 s).
    With ``at`` ((m,) row indices, repeats allowed), the quantities of those rows
    only, (m,) arrays: the same values as ``row_features(...)[name][at]``, at the
    cost of the m rows (the slopes and neighbours they read are looked up).

    Gaps are centre-to-centre distances capped at NO_VEHICLE_GAP_M, and
    NO_LANE_GAP_M towards a lane that does not exist (as in compute_features);
    a missing neighbour drives at our speed (relative speed 0). With ``visible``
    ((n_rows,) bool), only those rows count as neighbours (neighbour dropout).
    """
    if layouts is None:
        extended = neighbour_slopes = True
        slots = _ALL_SLOT_INDICES
    else:
        extended, neighbour_slopes, slots = _what_layouts_read(tuple(layouts))
    every_speed = rows.speed_mps
    # the window rows of an online step: their slopes and neighbours in one compiled call
    # (the numpy below stays the reference: the same bits)
    compiled = at is not None and not neighbour_slopes and visible is None
    if compiled:
        at = np.asarray(at, dtype=np.int64)
        # the kernels' types (no copies for the RowArrays this module builds)
        rows = RowArrays(*(np.asarray(column, dtype=dtype) for column, dtype in zip(
            (rows.vehicle_id, rows.frame, rows.s_m, rows.d_m, rows.speed_mps, rows.lane_id),
            (np.int64, np.int64, float, float, float, np.int64), strict=True)))
        every_speed = rows.speed_mps
        lateral_speed, acceleration, found = slopes_and_neighbours_at(
            rows.vehicle_id, rows.frame, rows.s_m, rows.d_m, every_speed, rows.lane_id,
            lanes.lane_count, at, np.asarray(slots, dtype=np.int64), LATERAL_SPEED_WINDOW,
            ACCELERATION_WINDOW, FRAME_DT_S)
    elif neighbour_slopes or at is None:  # the neighbour DOPs read the neighbours' slopes
        runs = find_runs_of(rows.vehicle_id, rows.frame)
        every_lateral_speed = trailing_slope(rows.d_m, runs, LATERAL_SPEED_WINDOW, FRAME_DT_S)
        every_acceleration = trailing_slope(every_speed, runs, ACCELERATION_WINDOW, FRAME_DT_S)
        lateral_speed = every_lateral_speed if at is None else every_lateral_speed[at]
        acceleration = every_acceleration if at is None else every_acceleration[at]
    else:
        lateral_speed, acceleration = trailing_slopes_at(
            ((rows.d_m, LATERAL_SPEED_WINDOW), (every_speed, ACCELERATION_WINDOW)),
            find_runs_of(rows.vehicle_id, rows.frame), FRAME_DT_S, at)
    names = [NEIGHBOUR_SLOTS[k] for k in slots]
    if compiled:
        assert at is not None
        (s, d, speed, lane, width, offset, has_left, has_right, present, within, gap,
         neutral_gap, rel_speed, neighbour_speed) = row_quantities_at(
            rows.s_m, rows.d_m, every_speed, rows.lane_id, at, found,
            np.array([_SLOT_SIDE[slot] for slot in names], dtype=np.int64),
            *_lane_centres_and_widths(lanes), NO_VEHICLE_GAP_M, NEUTRAL_GAP_M, NO_LANE_GAP_M)
    else:
        if at is None:
            s, d, speed, lane_id = rows.s_m, rows.d_m, every_speed, rows.lane_id
        else:
            s, d, speed, lane_id = (rows.s_m[at], rows.d_m[at], every_speed[at],
                                    rows.lane_id[at])
        # minimum/maximum, not np.clip: the same integers without clip's ~10 us of Python.
        lane = np.minimum(np.maximum(lane_id, 1), lanes.lane_count)
        # the ids are clipped onto the road just above: no need to check them
        width = lanes.lane_width_m(lane, check=False)
        offset = d - lanes.lane_center_m(lane, check=False)
        has_left = lanes.has_left(lane)
        has_right = lanes.has_right(lane)
    out: dict[str, np.ndarray] = {
        "acceleration_mps2": acceleration,
        "heading_rad": np.arctan2(lateral_speed, np.maximum(speed, HEADING_SPEED_FLOOR_MPS)),
        "lateral_offset_m": offset,
        "longitudinal_position_m": s,
        "left_lane_exists": has_left.astype(float),
        "right_lane_exists": has_right.astype(float),
        "speed_mps": speed,
        "lateral_speed_mps": lateral_speed,
        "lane_width_m": width,
        "lateral_offset_lanes": offset / width,
    }
    # (slot, row) matrices of the slots the layouts read, in NEIGHBOUR_SLOTS order.
    if not slots:
        return out
    if not compiled:
        neighbours = neighbour_row_matrix(rows.frame, rows.lane_id, rows.s_m, lanes.lane_count,
                                          at, visible, slots)
        present = neighbours >= 0
        safe = np.maximum(neighbours, 0)
        raw_gap = np.abs(rows.s_m[safe] - s)
        within = present & (raw_gap < NO_VEHICLE_GAP_M)
        gap = np.minimum(np.where(present, raw_gap, NO_VEHICLE_GAP_M), NO_VEHICLE_GAP_M)
        neutral_gap = np.where(within, raw_gap, NEUTRAL_GAP_M)
        for side, exists in (("left", has_left), ("right", has_right)):
            sided = [i for i, slot in enumerate(names) if slot.startswith(side + "_")]
            if sided:
                gap[sided] = np.where(exists, gap[sided], NO_LANE_GAP_M)
                neutral_gap[sided] = np.where(exists, neutral_gap[sided], NO_LANE_GAP_M)
        neighbour_speed = every_speed[safe]
        rel_speed = np.where(present, neighbour_speed - speed, 0.0)
    for k, slot in enumerate(names):
        out[f"gap_{slot}_m"] = gap[k]
        out[f"rel_speed_{slot}_mps"] = rel_speed[k]
        out[f"present_{slot}"] = within[k].astype(float)
        out[f"gap_or_neutral_{slot}_m"] = neutral_gap[k]
    if not extended:
        return out
    slot_speed = np.where(present, neighbour_speed, speed)
    for k, slot in enumerate(names):
        out[f"{slot}_speed_mps"] = slot_speed[k]
        # Neighbour-DOP channels.
        out[f"gap_m_{slot}"] = gap[k]
        out[f"rel_speed_mps_{slot}"] = rel_speed[k]
    if neighbour_slopes:
        slot_acceleration = np.where(present, every_acceleration[safe], 0.0)
        slot_lateral_speed = np.where(present, every_lateral_speed[safe], 0.0)
        for k, slot in enumerate(names):
            out[f"acceleration_mps2_{slot}"] = slot_acceleration[k]
            out[f"lateral_speed_mps_{slot}"] = slot_lateral_speed[k]
    if "front" in names:
        front_present = present[names.index("front")]
        out["headway_s"] = np.where(
            front_present, np.minimum(out["gap_front_m"] / np.maximum(speed, 1.0),
                                      MAX_HEADWAY_S), MAX_HEADWAY_S)
    if len(slots) < len(NEIGHBOUR_SLOTS):  # no factor asked for (they read every slot)
        return out
    v_p = out["front_speed_mps"]
    d_p = out["gap_front_m"]
    out["factor_vE_minus_vP"] = speed - v_p
    out["factor_vPL_minus_vP"] = out["left_front_speed_mps"] - v_p
    out["factor_vPR_minus_vP"] = out["right_front_speed_mps"] - v_p
    out["factor_dPL_minus_dP"] = out["gap_left_front_m"] - d_p
    out["factor_dPR_minus_dP"] = out["gap_right_front_m"] - d_p
    out["factor_dFL"] = out["gap_left_rear_m"]
    out["factor_dFR"] = out["gap_right_rear_m"]
    out["factor_vE_minus_vFL"] = speed - out["left_rear_speed_mps"]
    out["factor_vE_minus_vFR"] = speed - out["right_rear_speed_mps"]
    out["factor_dP_minus_vE_th"] = d_p - speed * time_headway_s
    return out


_ALL_SLOT_INDICES: tuple[int, ...] = tuple(range(len(NEIGHBOUR_SLOTS)))

_SLOT_SIDE: dict[str, int] = {slot: -1 if slot.startswith("left_") else
                              1 if slot.startswith("right_") else 0 for slot in NEIGHBOUR_SLOTS}
"""The side of each neighbour slot's lane: -1 left, 0 the own lane, 1 right."""


@functools.lru_cache(maxsize=16)
def _lane_centres_and_widths(lanes: LaneLayout) -> tuple[np.ndarray, np.ndarray]:
    """(lane_count,) centres and widths of ``lanes``' lanes 1.., read-only: the values
    LaneLayout's methods give each id (the compiled path looks them up)."""
    ids = np.arange(1, lanes.lane_count + 1)
    centres, widths = lanes.lane_center_m(ids), lanes.lane_width_m(ids)
    centres.flags.writeable = widths.flags.writeable = False
    return centres, widths


@functools.lru_cache(maxsize=32)
def _what_layouts_read(layouts: tuple[FeatureLayout, ...]) -> tuple[bool, bool, tuple[int, ...]]:
    """(the extended features?, the neighbours' slopes?, the slots read) of the layouts:
    the same few layouts every call of the planner, so worked out once each."""
    wanted = {f for layout in layouts for f in layout.features}
    return (not _EXTENDED_FEATURES.isdisjoint(wanted),
            not _NEIGHBOUR_SLOPE_FEATURES.isdisjoint(wanted), _slots_read(wanted))


def _slots_read(wanted: set[str]) -> tuple[int, ...]:
    """Indices of the NEIGHBOUR_SLOTS whose neighbours the ``wanted`` features read."""
    if not wanted.isdisjoint(FACTOR_FEATURES):
        return _ALL_SLOT_INDICES
    read = {k for k, slot in enumerate(NEIGHBOUR_SLOTS)
            if not wanted.isdisjoint(_SLOT_FEATURES[slot])}
    if "headway_s" in wanted:
        read.add(NEIGHBOUR_SLOTS.index("front"))
    return tuple(sorted(read))


_SLOT_FEATURES: dict[str, frozenset[str]] = {slot: frozenset((
    f"gap_{slot}_m", f"rel_speed_{slot}_mps", f"present_{slot}", f"gap_or_neutral_{slot}_m",
    f"{slot}_speed_mps", f"gap_m_{slot}", f"rel_speed_mps_{slot}", f"acceleration_mps2_{slot}",
    f"lateral_speed_mps_{slot}")) for slot in NEIGHBOUR_SLOTS}
"""The features of each neighbour slot (headway_s reads the front one, the factors all)."""


_EXTENDED_FEATURES: frozenset[str] = frozenset(
    FACTOR_FEATURES + NEIGHBOUR_DOP_FEATURES + ("headway_s",)
    + tuple(f"{slot}_speed_mps" for slot in NEIGHBOUR_SLOTS))
"""What row_features computes only for a layout that asks for it."""
_NEIGHBOUR_SLOPE_FEATURES: frozenset[str] = frozenset(
    f"{kind}_{slot}" for kind in ("acceleration_mps2", "lateral_speed_mps")
    for slot in NEIGHBOUR_SLOTS)
"""The neighbour-DOP channels that need every row's slopes, not only those asked for."""


def feature_matrix(
    rows: RowArrays, lanes: LaneLayout, layout: FeatureLayout,
    time_headway_s: float = DEFAULT_TIME_HEADWAY_S, visible: np.ndarray | None = None,
) -> np.ndarray:
    """(n_rows, n_features) float32 matrix of ``layout``'s columns (``visible``: see
    :func:`row_features`)."""
    return select_features(row_features(rows, lanes, time_headway_s, visible=visible), layout)


def select_features(values: dict[str, np.ndarray], layout: FeatureLayout) -> np.ndarray:
    """Stack the ``layout`` columns of a :func:`row_features` result, (n_rows, n_features)
    float32."""
    names = layout.features
    if not names:
        raise ValueError(f"layout {layout.name!r} has no features")
    missing = [f for f in names if f not in values]
    if missing:
        raise ValueError(f"layout {layout.name!r} asks for unknown feature(s) {missing}")
    # each column cast into its place: the values of stack(...).astype(float32), without
    # the float64 matrix in between
    out = np.empty((np.shape(values[names[0]])[0], len(names)), dtype=np.float32)
    for k, name in enumerate(names):
        out[:, k] = values[name]
    return out


def style_targets(trajectories: Trajectories) -> np.ndarray:
    """(n_rows,) aggressiveness target per row, NaN where the style is unknown."""
    styles = trajectories.table["driver_style"].to_numpy()
    return np.array([STYLE_TARGETS.get(str(s), np.nan) for s in styles], dtype=np.float32)


@dataclass(frozen=True)
class Normalisation:
    """Per-feature affine normalisation x -> (x - mean) / std; (n_features,) each."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> Normalisation:
        flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
        std = flat.std(axis=0)
        return cls(flat.mean(axis=0).astype(np.float32),
                   np.where(std > 1e-6, std, 1.0).astype(np.float32))

    def apply(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)


@dataclass(frozen=True)
class SegmentArrays:
    """Model inputs of a set of track segments.

    x: (k, history, n_features) float32, oldest frame first, in the layout's order.
    label: (k,) int64 class index (INTENT_LABELS order).
    style: (k,) float32 aggressiveness target of the segment's vehicle, NaN = unknown.
    end_row: (k,) table row of each segment's last frame.
    """

    x: np.ndarray
    label: np.ndarray
    style: np.ndarray
    end_row: np.ndarray

    def __len__(self) -> int:
        return int(self.label.size)

    def counts(self) -> dict[str, int]:
        return {name: int((self.label == k).sum()) for k, name in enumerate(INTENT_LABELS)}

    @staticmethod
    def concatenate(parts: Sequence[SegmentArrays]) -> SegmentArrays:
        return SegmentArrays(np.concatenate([p.x for p in parts]),
                             np.concatenate([p.label for p in parts]),
                             np.concatenate([p.style for p in parts]),
                             np.concatenate([p.end_row for p in parts]))


def segment_arrays(
    matrix: np.ndarray, labels: Labels, style: np.ndarray, history: int,
    end_rows: np.ndarray | None = None,
) -> SegmentArrays:
    """Gather the (history, n_features) windows ending on ``end_rows`` (default:
    every row with a full history)."""
    segments = make_segments(labels, history, end_rows)
    rows = segments.rows()
    return SegmentArrays(matrix[rows], segments.label, style[segments.end_row],
                         segments.end_row)
