"""The paper's lane-change labelling (section III.A), vectorised over a whole table.

1. Lane-change points: the frame at which a vehicle's centre has crossed a lane
   divider (its lane id moves by one between consecutive frames).
2. Heading theta = atan2(d_dot, s_dot) from the smoothed lateral position;
   around each point, over [t - 2 s, t + 2 s], the manoeuvre runs while the
   heading points towards the target lane with |theta| >= theta_bound. Its
   first and last such frames are the start and end of the lane change.
3. Every frame from start to end is labelled left or right, all others keep.
4. Segments of n consecutive frames take the label of their n-th frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd

from predictors.data.schema import FRAME_RATE_HZ, Trajectories
from predictors.messages import INTENT_LABELS, KEEP, LEFT, RIGHT
from predictors.settings import settings_from_dict

HISTORY_LENGTHS: tuple[int, ...] = (6, 9, 12)
"""History lengths n the paper compares [frames at 10 Hz]."""


@dataclass(frozen=True)
class LabellingSettings:
    theta_bound_rad: float = 0.02
    """|heading| that marks the start and end of a lane change [rad]. On recorded
    highway-env lane changes (2-4 s of lateral motion) 0.03 rad ended the label
    1.2 s before the lateral motion settles; 0.02 ends it 0.2 s later, with the
    same start (which the centred smoothing already puts ~0.3 s before the
    motion begins) and still ~2x the heading noise of 0.3 m position noise."""
    window_s: float = 2.0
    """delta t: half-width of the window searched around a lane-change point [s]."""
    smoothing_s: float = 1.0
    """Width of the centred moving average applied to lateral positions before
    taking headings [s]; NGSIM lateral positions are noisy."""
    min_dwell_s: float = 1.0
    """A lane change reversed within this time is lane-id flicker, not a change [s]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"labelling setting {f.name} must be a finite number >= 0, "
                                 f"got {value!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> LabellingSettings:
        return settings_from_dict(cls, values, "labelling")


@dataclass(frozen=True)
class Runs:
    """Contiguous pieces of the table: one vehicle, consecutive frames.

    run_start: (n_rows,) row index where each row's run begins.
    run_end: (n_rows,) row index one past each row's run end.
    """

    run_start: np.ndarray
    run_end: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """(n_rows,) index of each row inside its run."""
        return np.arange(self.run_start.size) - self.run_start


def find_runs(table: pd.DataFrame) -> Runs:
    return find_runs_of(table["vehicle_id"].to_numpy(), table["frame"].to_numpy())


def find_runs_of(vehicle_id: np.ndarray, frame: np.ndarray) -> Runs:
    """Runs of (n,) rows sorted by vehicle then frame, given as bare arrays."""
    n = vehicle_id.size
    breaks = np.ones(n, dtype=bool)
    breaks[1:] = (vehicle_id[1:] != vehicle_id[:-1]) | (frame[1:] != frame[:-1] + 1)
    starts = np.flatnonzero(breaks)
    ends = np.append(starts[1:], n)
    lengths = ends - starts
    return Runs(np.repeat(starts, lengths), np.repeat(ends, lengths))


def smooth_within_runs(values: np.ndarray, runs: Runs, half_window: int) -> np.ndarray:
    """Centred moving average of ``values`` that never mixes two runs; the
    window shrinks at the ends of a run."""
    if half_window <= 0:
        return values.astype(float)
    index = np.arange(values.size)
    lo = np.maximum(index - half_window, runs.run_start)
    hi = np.minimum(index + half_window, runs.run_end - 1)
    cumulative = np.concatenate([[0.0], np.cumsum(values, dtype=float)])
    return (cumulative[hi + 1] - cumulative[lo]) / (hi - lo + 1)


def derivative_within_runs(values: np.ndarray, runs: Runs, dt_s: float) -> np.ndarray:
    """Central differences inside each run, one-sided at its ends, 0 for a
    single-frame run."""
    index = np.arange(values.size)
    after = np.minimum(index + 1, runs.run_end - 1)
    before = np.maximum(index - 1, runs.run_start)
    steps = after - before
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (values[after] - values[before]) / (steps * dt_s)
    return np.where(steps > 0, slope, 0.0)


def lateral_kinematics(
    trajectories: Trajectories, settings: LabellingSettings, runs: Runs | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed lateral speed [m/s] and heading relative to the road [rad] per
    row; positive heading points to the right (towards larger lane ids)."""
    table = trajectories.table
    runs = runs or find_runs(table)
    half = int(round(settings.smoothing_s * FRAME_RATE_HZ / 2))
    d_smooth = smooth_within_runs(table["d_m"].to_numpy(), runs, half)
    lateral_speed = derivative_within_runs(d_smooth, runs, 1.0 / FRAME_RATE_HZ)
    speed = np.maximum(table["speed_mps"].to_numpy(), 0.1)  # standing cars: no heading blow-up
    return lateral_speed, np.arctan2(lateral_speed, speed)


@dataclass(frozen=True)
class Labels:
    """The labelling of one table.

    label: (n_rows,) class index per row (INTENT_LABELS order).
    heading_rad: (n_rows,) smoothed heading per row.
    lane_changes: one row per lane change: vehicle_id, direction ("left" or
        "right"), change_row / start_row / end_row (row indices into the table)
        and change_frame / start_frame / end_frame.
    runs: the contiguous runs the labelling used.
    """

    label: np.ndarray
    heading_rad: np.ndarray
    lateral_speed_mps: np.ndarray
    lane_changes: pd.DataFrame
    runs: Runs

    def counts(self) -> dict[str, int]:
        return {name: int((self.label == k).sum()) for k, name in enumerate(INTENT_LABELS)}


def label_lane_changes(
    trajectories: Trajectories, settings: LabellingSettings | None = None
) -> Labels:
    """Label every frame of every vehicle left / keep / right."""
    settings = settings or LabellingSettings()
    table = trajectories.table
    runs = find_runs(table)
    lateral_speed, heading = lateral_kinematics(trajectories, settings, runs)
    change_rows, direction = _lane_change_points(table, runs, settings)

    # Search at most window_s either side of each point, never outside its run.
    reach = int(round(settings.window_s * FRAME_RATE_HZ))
    towards_target = np.where(direction == LEFT, -1.0, 1.0)
    offsets = np.arange(0, reach + 1)
    start_rows = _manoeuvre_edge(change_rows, -offsets, runs, heading, towards_target, settings)
    end_rows = _manoeuvre_edge(change_rows, offsets, runs, heading, towards_target, settings)

    label = np.full(len(table), KEEP, dtype=np.int64)
    for cls in (LEFT, RIGHT):
        chosen = direction == cls
        marks = np.zeros(len(table) + 1, dtype=np.int64)
        np.add.at(marks, start_rows[chosen], 1)
        np.add.at(marks, end_rows[chosen] + 1, -1)
        label[np.cumsum(marks[:-1]) > 0] = cls

    frame = table["frame"].to_numpy()
    lane_changes = pd.DataFrame({
        "vehicle_id": table["vehicle_id"].to_numpy()[change_rows],
        "direction": np.array(INTENT_LABELS, dtype=object)[direction],
        "change_row": change_rows,
        "start_row": start_rows,
        "end_row": end_rows,
        "change_frame": frame[change_rows],
        "start_frame": frame[start_rows],
        "end_frame": frame[end_rows],
    })
    return Labels(label, heading, lateral_speed, lane_changes, runs)


def _lane_change_points(
    table: pd.DataFrame, runs: Runs, settings: LabellingSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Rows where the lane id moved by one since the previous frame of the same
    run, without the flicker pairs that move back within min_dwell_s."""
    lane = table["lane_id"].to_numpy()
    step = np.zeros(lane.size, dtype=np.int64)
    inside = runs.position > 0
    step[inside] = lane[inside] - lane[np.flatnonzero(inside) - 1]
    rows = np.flatnonzero(np.abs(step) == 1)
    moves = step[rows]
    dwell = int(round(settings.min_dwell_s * FRAME_RATE_HZ))
    if rows.size > 1 and dwell > 0:
        same_run = runs.run_start[rows[1:]] == runs.run_start[rows[:-1]]
        flicker = same_run & (moves[1:] == -moves[:-1]) & (rows[1:] - rows[:-1] <= dwell)
        drop = np.zeros(rows.size, dtype=bool)
        drop[:-1] |= flicker
        drop[1:] |= flicker
        rows, moves = rows[~drop], moves[~drop]
    # Lane ids grow to the right: a smaller id is a change to the left.
    return rows, np.where(moves < 0, LEFT, RIGHT)


def _manoeuvre_edge(
    change_rows: np.ndarray,
    offsets: np.ndarray,
    runs: Runs,
    heading: np.ndarray,
    towards_target: np.ndarray,
    settings: LabellingSettings,
) -> np.ndarray:
    """Walk from each change point along ``offsets`` (0, +-1, +-2, ...) while the
    heading points to the target lane with |theta| >= theta_bound; return the
    last row of that stretch (the point itself if it never does)."""
    if change_rows.size == 0:
        return change_rows.copy()
    candidates = change_rows[:, None] + offsets[None, :]
    in_run = (candidates >= runs.run_start[change_rows, None]) & (
        candidates < runs.run_end[change_rows, None]
    )
    safe = np.clip(candidates, 0, heading.size - 1)
    steering = (heading[safe] * towards_target[:, None] >= settings.theta_bound_rad) & in_run
    steering[:, 0] = True  # the lane-change point always belongs to the manoeuvre
    # Length of the unbroken stretch from the point onwards.
    broken = ~steering
    first_break = np.where(broken.any(axis=1), broken.argmax(axis=1), offsets.size)
    return change_rows + offsets[first_break - 1]


@dataclass(frozen=True)
class Segments:
    """Track segments of ``history`` consecutive frames of one vehicle.

    end_row: (k,) table row of each segment's n-th (last) frame; its frames are
        rows end_row - history + 1 .. end_row.
    label: (k,) class of each segment (the label of its n-th frame).
    """

    end_row: np.ndarray
    label: np.ndarray
    history: int

    def __len__(self) -> int:
        return int(self.end_row.size)

    def counts(self) -> dict[str, int]:
        return {name: int((self.label == k).sum()) for k, name in enumerate(INTENT_LABELS)}

    def rows(self) -> np.ndarray:
        """(k, history) table rows of every segment, oldest first."""
        return self.end_row[:, None] - np.arange(self.history - 1, -1, -1)[None, :]

    def subset(self, chosen: np.ndarray) -> Segments:
        return Segments(self.end_row[chosen], self.label[chosen], self.history)


def make_segments(labels: Labels, history: int, rows: np.ndarray | None = None) -> Segments:
    """Every window of ``history`` consecutive frames of one vehicle, optionally
    only those ending on the table rows ``rows`` (a boolean mask or indices)."""
    if history < 1:
        raise ValueError(f"history must be at least 1 frame, got {history}")
    complete = labels.runs.position >= history - 1
    if rows is not None:
        mask = np.zeros(complete.size, dtype=bool)
        mask[rows] = True
        complete &= mask
    end_row = np.flatnonzero(complete)
    return Segments(end_row, labels.label[end_row], history)


def balance_segments(
    segments: Segments, per_class: int | None = None, seed: int = 0
) -> Segments:
    """The paper's class balancing: draw the same number N of segments from the
    left, keep and right pools (N = the smallest pool unless given), shuffled."""
    pools = [np.flatnonzero(segments.label == k) for k in range(len(INTENT_LABELS))]
    smallest = min(pool.size for pool in pools)
    n = smallest if per_class is None else per_class
    if n > smallest:
        sizes = {name: pool.size for name, pool in zip(INTENT_LABELS, pools, strict=True)}
        raise ValueError(f"cannot draw {n} segments per class: the pools hold {sizes}")
    if n == 0:
        sizes = {name: pool.size for name, pool in zip(INTENT_LABELS, pools, strict=True)}
        raise ValueError(f"cannot balance: a class has no segments ({sizes})")
    rng = np.random.default_rng(seed)
    chosen = np.concatenate([rng.choice(pool, size=n, replace=False) for pool in pools])
    rng.shuffle(chosen)
    return segments.subset(chosen)


@dataclass(frozen=True)
class SplitSettings:
    drop_first_s: float = 300.0
    """Warm-up dropped from the start of the recording [s] (paper: 5 min)."""
    test_s: float = 120.0
    """Duration of the test part that follows [s] (paper: 2 min); the rest trains."""

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> SplitSettings:
        return settings_from_dict(cls, values, "split")


@dataclass(frozen=True)
class Split:
    """Which vehicles' segments train and which test; no vehicle on both sides."""

    train_vehicles: np.ndarray
    test_vehicles: np.ndarray
    dropped_vehicles: np.ndarray

    def rows(self, trajectories: Trajectories, part: str) -> np.ndarray:
        """Boolean row mask of the 'train' or 'test' part."""
        vehicles = {"train": self.train_vehicles, "test": self.test_vehicles}[part]
        return trajectories.table["vehicle_id"].isin(vehicles).to_numpy()


def split_by_time(trajectories: Trajectories, settings: SplitSettings | None = None) -> Split:
    """The paper's time split: drop the first minutes, test on the next ones,
    train on the rest. Each vehicle goes wholly to the part that holds the
    midpoint of its time on the road, so no vehicle appears on both sides."""
    settings = settings or SplitSettings()
    table = trajectories.table
    times = table.groupby("vehicle_id")["time_s"].agg(["min", "max"])
    midpoint = 0.5 * (times["min"] + times["max"])
    t0 = float(table["time_s"].min())
    test_start = t0 + settings.drop_first_s
    train_start = test_start + settings.test_s
    dropped = times.index[midpoint < test_start].to_numpy()
    test = times.index[(midpoint >= test_start) & (midpoint < train_start)].to_numpy()
    train = times.index[midpoint >= train_start].to_numpy()
    span = float(table["time_s"].max()) - t0
    if test.size == 0 or train.size == 0:
        raise ValueError(
            f"time split leaves {test.size} test and {train.size} training vehicles: the "
            f"recording spans {span:.0f} s, the split drops {settings.drop_first_s:.0f} s and "
            f"tests on the next {settings.test_s:.0f} s; record longer or shorten the split"
        )
    return Split(train, test, dropped)
