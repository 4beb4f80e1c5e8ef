"""What the planner sees of highway-env: ground truth or a noisy sensor + tracker.

The ``sensing:`` section of a scenario chooses the source:

    sensing:
      source: tracker        # "truth" (default) or "tracker"
      s_std_m: 1.5           # any SensingSettings key (the sensor's noise)
      tracker: {imm: true}   # any TrackerSettings key

With ``source: truth`` the tracks are the true states of the vehicles within
the sensor range, with a small fixed covariance and a true 10 Hz history. With
``source: tracker`` every step draws a scan with :func:`sense` and fuses it in
the :class:`Tracker`; the tracker assumes the sensor's noise unless its own
section says otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from predictors.messages import KEEP, LEFT, RIGHT, TRACK_HISTORY, IntentDistribution, Track
from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout
from predictors.tracking.highway_truth import true_states_from_road
from predictors.tracking.sensing import SensingSettings, TrueStates, sense
from predictors.tracking.tracker import Tracker, TrackerSettings

SENSING_SOURCES: tuple[str, ...] = ("truth", "tracker")
TRUTH_POSITION_STD_M = 0.1  # [m] covariance given to true tracks: the planner needs one > 0
TRUTH_SPEED_STD_MPS = 0.1  # [m/s]
TRUTH_HISTORY_ROWS = 30  # 3 s at 10 Hz, the tracker's default history length
_TRUTH_COVARIANCE = np.diag([TRUTH_POSITION_STD_M**2, TRUTH_POSITION_STD_M**2,
                             TRUTH_SPEED_STD_MPS**2, TRUTH_SPEED_STD_MPS**2])
_TRUTH_COVARIANCE.flags.writeable = False
STYLE_AGGRESSIVENESS: dict[str, float] = {"aggressive": 1.0, "idm": 0.5, "defensive": 0.0}
"""True driving style -> the IntentDistribution aggressiveness the oracle hands in."""


@dataclass(frozen=True)
class PerceptionSettings:
    """The ``sensing:`` section: source, sensor noise, tracker."""

    source: str = "truth"
    sensing: SensingSettings = field(default_factory=SensingSettings)
    tracker: TrackerSettings = field(default_factory=TrackerSettings)

    def __post_init__(self) -> None:
        if self.source not in SENSING_SOURCES:
            raise ValueError(f"sensing source must be one of {SENSING_SOURCES}, got "
                             f"{self.source!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> PerceptionSettings:
        """From a scenario's ``sensing:`` section; an unknown key is a ValueError naming it."""
        values = dict(data or {})
        source = values.pop("source", "truth")
        tracker_values = values.pop("tracker", {}) or {}
        if not isinstance(tracker_values, Mapping):
            raise ValueError("sensing tracker must be a mapping of TrackerSettings keys")
        known = {f.name for f in fields(SensingSettings)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown sensing setting(s) {unknown}; valid keys are "
                             f"{sorted(known | {'source', 'tracker'})}")
        sensing = SensingSettings.from_dict(values)
        # The tracker assumes the sensor's noise unless told otherwise.
        matched = {"s_std_m": sensing.s_std_m, "d_std_m": sensing.d_std_m,
                   "s_dot_std_mps": sensing.s_dot_std_mps, "d_dot_std_mps": sensing.d_dot_std_mps}
        tracker = TrackerSettings.from_dict({**matched, **dict(tracker_values)})
        return cls(source=str(source), sensing=sensing, tracker=tracker)

    def with_source(self, source: str) -> PerceptionSettings:
        return replace(self, source=source)


class Perception:
    """``reset(seed)`` per episode, then ``observe(road, ego_vehicle, t)`` every step.

    Track ids are the vehicles' indices in ``road.vehicles`` with ``truth``, the
    tracker's ids with ``tracker``; :meth:`true_intents` maps either to the true
    intents of the vehicles behind them (the oracle baseline's input).
    """

    def __init__(self, settings: PerceptionSettings,
                 lane_width_m: float = HIGHWAY_ENV_LANE_WIDTH_M) -> None:
        self.settings = settings
        self.lane_width_m = lane_width_m
        self._tracker = Tracker(settings.tracker) if settings.source == "tracker" else None
        self.reset(0)

    def reset(self, seed: int) -> None:
        self.last_truth: TrueStates | None = None
        """The true states of the last ``observe`` call (for scoring, never the planner)."""
        self._rng = np.random.default_rng(seed)
        self._history = _TruthHistories(TRUTH_HISTORY_ROWS)
        self._track_to_truth: dict[int, int] = {}
        if self._tracker is not None:
            self._tracker.reset()

    def observe(self, road: Any, ego_vehicle: Any, time_s: float) -> tuple[Track, ...]:
        truth = true_states_from_road(road, ego_vehicle, self.lane_width_m)
        self.last_truth = truth
        ego_s = float(ego_vehicle.position[0])
        if self._tracker is None:
            return self._truth_tracks(truth, ego_s, time_s)
        scan = sense(truth, ego_s, self._rng, self.settings.sensing)
        tracks = self._tracker.step(scan, time_s)
        self._track_to_truth = {
            track_id: int(scan.truth_id[k])
            for track_id, k in self._tracker.last_assignment.items()
        }
        return tracks

    def advance(self, road: Any, ego_vehicle: Any, time_s: float) -> None:
        """One sensor step without tracks for a planner: what :meth:`observe` does to the
        histories, the tracker and the sensor's random stream, so the next ``observe``
        sees the same as if every step had been observed (the loop between two planner
        calls, ``SimSettings.planner_hz``)."""
        truth = true_states_from_road(road, ego_vehicle, self.lane_width_m)
        self.last_truth = truth
        ego_s = float(ego_vehicle.position[0])
        if self._tracker is None:
            self._truth_rows(truth, ego_s, time_s)
            return
        scan = sense(truth, ego_s, self._rng, self.settings.sensing)
        self._tracker.update(scan, time_s)  # the tracks are built when observed

    def _truth_rows(self, truth: TrueStates, ego_s: float, time_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The visible vehicles' indices in ``truth`` and their ids, their rows now
        (time, state) appended to their histories; the histories of the others are
        dropped."""
        if not math.isfinite(time_s):
            raise ValueError(f"perception time must be finite, got {time_s}")
        # (the states are finite: TrueStates checks them)
        visible = np.flatnonzero(np.abs(truth.s - ego_s) <= self.settings.sensing.range_m)
        ids = truth.ids[visible]
        self._history.append(ids, time_s, truth.states[visible])
        return visible, ids

    def _truth_tracks(self, truth: TrueStates, ego_s: float, time_s: float
                      ) -> tuple[Track, ...]:
        visible, ids = self._truth_rows(truth, ego_s, time_s)
        covariance = _TRUTH_COVARIANCE  # read-only, shared: Tracks are never written to
        vids = ids.tolist()
        histories = self._history.histories(ids)
        # Rows of a checked TrueStates (finite float64) in the buffer's shapes: skip the
        # per-Track checks, which cost as much as the rest of a truth step.
        tracks = tuple(
            Track.from_validated(vid, history[-1, 1:], covariance, history, length, width,
                                 0.0, None, None)
            for vid, history, length, width in zip(
                vids, histories, truth.length_m[visible].tolist(),
                truth.width_m[visible].tolist(), strict=True))
        self._track_to_truth.update(zip(vids, vids, strict=True))
        return tracks

    def true_intents(self, road: Any, tracks: tuple[Track, ...],
                     styles: Mapping[int, str],
                     lanes: LaneLayout | None = None) -> dict[int, IntentDistribution]:
        """The true intent of the vehicle behind each track: its IDM/MOBIL target lane
        against its current lane, and its driving style. A vehicle outside ``lanes``
        (an on-ramp, whose lanes highway-env numbers on their own) is merging: its move
        is towards the road. Tracks without a true vehicle (false alarms, coasting
        tracks) get ``keep`` with unknown style."""
        intents = {}
        for track in tracks:
            probabilities = np.zeros(3)
            aggressiveness = 0.5
            vid = self._track_to_truth.get(track.track_id)
            if vid is None or vid < 0 or vid >= len(road.vehicles):
                probabilities[KEEP] = 1.0
            else:
                vehicle = road.vehicles[vid]
                now = vehicle.lane_index[2]
                target = getattr(vehicle, "target_lane_index", vehicle.lane_index)[2]
                move = LEFT if target < now else RIGHT if target > now else KEEP
                if lanes is not None and track.d > lanes.boundaries_m[-1]:
                    move = LEFT  # on a ramp right of the road: merging in
                elif lanes is not None and track.d < lanes.boundaries_m[0]:
                    move = RIGHT
                probabilities[move] = 1.0
                aggressiveness = STYLE_AGGRESSIVENESS.get(styles.get(vid, "idm"), 0.5)
            intents[track.track_id] = IntentDistribution(track.track_id, probabilities,
                                                         aggressiveness)
        return intents


class _TruthHistories:
    """The true 10 Hz rows (time, state) of the vehicles in sensor range, each
    vehicle's last ``rows`` since it came into range, as read-only views.

    One buffer (vehicle id, step, row) written a step at a time: a history is a
    slice of its vehicle's row, never copied. A cell is written once, after every
    view that could hold it was made, so views handed out stay as they were; a full
    buffer is replaced by a new one holding the last ``rows - 1`` steps (the old one
    lives on in the views that still use it).
    """

    STEPS = 128  # steps one buffer holds before it is replaced

    def __init__(self, rows: int) -> None:
        if not 1 <= rows <= self.STEPS:  # a replaced buffer keeps rows - 1 steps
            raise ValueError(f"_TruthHistories: rows must lie in [1, {self.STEPS}], got {rows}")
        self.rows = rows
        self._buffer = np.zeros((0, self.STEPS, len(TRACK_HISTORY)))
        self._buffer.flags.writeable = False
        self._lengths = np.zeros(0, dtype=np.int64)
        self._step = 0  # the buffer's next free step

    def append(self, ids: np.ndarray, time_s: float, states: np.ndarray) -> None:
        """The rows now (time, state) of the vehicles ``ids`` (int, >= 0; ``states``
        (n, 4)); every other vehicle's history ends."""
        buffer = self._buffer
        needed = int(ids.max()) + 1 if ids.size else 0
        if self._step == self.STEPS or needed > buffer.shape[0]:
            keep = min(self._step, self.rows - 1)
            grown = np.zeros((max(needed, buffer.shape[0]), self.STEPS, buffer.shape[2]))
            grown[:buffer.shape[0], :keep] = buffer[:, self._step - keep:self._step]
            lengths = np.zeros(grown.shape[0], dtype=np.int64)
            lengths[:self._lengths.size] = self._lengths
            buffer, self._lengths, self._step = grown, lengths, keep
        else:
            buffer.flags.writeable = True  # the views made so far stay read-only
        lengths = np.zeros_like(self._lengths)
        lengths[ids] = np.minimum(self._lengths[ids] + 1, self.rows)
        self._lengths = lengths
        now = buffer[:, self._step]
        now[ids, 0] = time_s
        now[ids, 1:] = states
        buffer.flags.writeable = False
        self._buffer = buffer
        self._step += 1

    def histories(self, ids: np.ndarray) -> list[np.ndarray]:
        """The (n, 5) histories of ``ids`` (vehicles of the last :meth:`append`),
        oldest row first, read-only."""
        end = self._step
        buffer = self._buffer
        return [buffer[vid, end - length:end]
                for vid, length in zip(ids.tolist(), self._lengths[ids].tolist(), strict=True)]
