"""The one small planner interface shared by the hybrid planner and every baseline."""

from __future__ import annotations

import abc
import dataclasses
import math
import time
from collections import Counter

import numpy as np

from planner.messages import Decision, Observation, PlannedTrajectory
from planner.mpc import braking_profile
from predictors.road import LaneLayout

ERROR_BRAKING_MPS2 = 6.0  # [m/s^2] the braking of a fallback after a planner error (the
# MPC's default max_braking_mps2: firm, well inside what the tyres give on a dry road)
ERROR_HORIZON_S = 5.0  # [s] length of that fallback's trajectory
ERROR_DT_S = 0.2  # [s]


class Planner(abc.ABC):
    """``reset(lanes)`` once per episode, then ``plan(observation)`` every step.

    The public ``plan`` checks the observation (:meth:`check_observation`), times the
    subclass's ``_plan`` and records the wall time in the returned Decision, so every
    planner reports latency the same way. It never raises into the loop (Ctrl-C
    aside): an observation it cannot act on, an exception inside ``_plan`` or a
    decision with non-finite controls become a fallback Decision (keep the lane, brake)
    whose ``error`` says why.
    """

    name: str = "planner"

    def __init__(self) -> None:
        self._lanes: LaneLayout | None = None
        self.decision_times_s: list[float] = []
        self._checked_states: tuple[Observation, tuple[np.ndarray, np.ndarray] | None] | None = None

    def reset(self, lanes: LaneLayout) -> None:
        self._lanes = lanes
        self.decision_times_s = []
        self._reset(lanes)

    def plan(self, observation: Observation) -> Decision:
        if self._lanes is None:  # a programming error, not a bad scene
            raise RuntimeError(f"{type(self).__name__}.plan() called before reset(lanes)")
        start = time.perf_counter()
        reason = self.check_observation(observation)
        if reason:
            decision = self._error_decision(observation, f"invalid observation: {reason}")
        else:
            try:
                decision = self._plan(observation)
                reason = non_finite_controls(decision)
            except Exception as error:  # the loop must go on; the reason is kept
                reason = f"{type(error).__name__}: {' '.join(str(error).split())}"
            if reason:
                decision = self._error_decision(observation, reason)
        elapsed = time.perf_counter() - start
        self.decision_times_s.append(elapsed)
        return dataclasses.replace(decision, solve_time_s=elapsed)

    def check_observation(self, observation: Observation) -> str:
        """Why ``observation`` cannot be planned on ("" when it can): NaN or infinite
        states or covariances, negative variances, duplicate track ids."""
        reason, states = _observation_problem(observation)
        # the stacked track states the checks made, for a _plan that needs them too
        self._checked_states = (observation, states) if not reason else None
        return reason

    def checked_states(self, observation: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(n, 4) means and (n, 4, 4) covariances of ``observation.tracks`` (float64), as
        ``check_observation`` stacked them when it last passed this observation; else
        stacked now."""
        checked = getattr(self, "_checked_states", None)
        if checked is not None and checked[0] is observation and checked[1] is not None:
            return checked[1]
        tracks = observation.tracks
        return (np.array([t.mean for t in tracks], dtype=float).reshape(len(tracks), 4),
                np.array([t.covariance for t in tracks], dtype=float).reshape(len(tracks), 4, 4))

    def _error_decision(self, observation: Observation, reason: str) -> Decision:
        """The fallback after an error; subclasses may brake more cleverly, but must
        not raise."""
        return error_fallback(observation, reason)

    def _reset(self, lanes: LaneLayout) -> None:  # noqa: B027 - optional hook
        """Per-episode set-up; the default keeps no state."""

    @abc.abstractmethod
    def _plan(self, observation: Observation) -> Decision:
        """Decide for one step."""


def observation_problem(observation: Observation) -> str:
    """The first problem of ``observation`` a planner cannot act on, "" if none."""
    return _observation_problem(observation)[0]


def _observation_problem(observation: Observation
                         ) -> tuple[str, tuple[np.ndarray, np.ndarray] | None]:
    """observation_problem, and the tracks' stacked (n, 4) means and (n, 4, 4)
    covariances when they have the right shapes (None otherwise)."""
    ego = observation.ego
    ego_values = (ego.s_m, ego.d_m, ego.speed_mps, ego.acceleration_mps2,
                  ego.lateral_speed_mps, ego.length_m, ego.width_m)
    if not all(math.isfinite(v) for v in ego_values):
        return f"ego state has NaN or infinite values: {ego}", None
    tracks = observation.tracks
    if not tracks:
        return "", (np.zeros((0, 4)), np.zeros((0, 4, 4)))
    try:
        means = np.array([t.mean for t in tracks], dtype=float)
        covariances = np.array([t.covariance for t in tracks], dtype=float)
    except (ValueError, TypeError) as error:
        return f"track states of different shapes: {error}", None
    if means.shape != (len(tracks), 4) or covariances.shape != (len(tracks), 4, 4):
        return (f"track means {means.shape[1:]} / covariances {covariances.shape[1:]}, "
                "expected (4,) / (4, 4)"), None
    states = (means, covariances)
    # each test on the whole batch first; the offending track is looked for only then
    if not (np.isfinite(means).all() and np.isfinite(covariances).all()):
        ok = np.isfinite(means).all(axis=1) & np.isfinite(covariances).all(axis=(1, 2))
        track = tracks[int(np.flatnonzero(~ok)[0])]
        return f"track {track.track_id} has NaN or infinite state or covariance", states
    variances = np.diagonal(covariances, axis1=1, axis2=2)
    if (variances < 0).any():
        track = tracks[int(np.flatnonzero((variances < 0).any(axis=1))[0])]
        return (f"track {track.track_id} has a negative variance "
                f"{np.diag(track.covariance)}"), states
    sizes = np.array([(t.length_m, t.width_m) for t in tracks], dtype=float)
    if not (np.isfinite(sizes).all() and (sizes > 0).all()):
        track = tracks[int(np.flatnonzero(~(np.isfinite(sizes) & (sizes > 0)).all(axis=1))[0])]
        return (f"track {track.track_id} has length {track.length_m} / width "
                f"{track.width_m}"), states
    ids = [t.track_id for t in tracks]
    if len(set(ids)) != len(ids):
        counts = Counter(ids)
        return (f"duplicate track id(s) {sorted(i for i, n in counts.items() if n > 1)}",
                states)
    return "", states


def non_finite_controls(decision: Decision) -> str:
    """Why ``decision`` cannot be applied ("" when it can): NaN or infinite controls."""
    if not (math.isfinite(decision.acceleration_mps2) and math.isfinite(decision.target_d_m)):
        return (f"non-finite controls: acceleration {decision.acceleration_mps2}, target d "
                f"{decision.target_d_m}")
    traj = decision.trajectory
    for name in ("t_s", "s_m", "d_m", "speed_mps", "acceleration_mps2"):
        if not np.all(np.isfinite(getattr(traj, name))):
            return f"non-finite planned trajectory ({name})"
    return ""


def error_fallback(observation: Observation, reason: str,
                   braking_mps2: float = ERROR_BRAKING_MPS2) -> Decision:
    """Keep the lane the ego is in and brake at ``braking_mps2`` to a stop; ``error``
    holds ``reason``. Needs nothing but the ego's state (checked finite at its door)."""
    ego, lanes = observation.ego, observation.lanes
    lane = ego.lane_id
    centre = float(lanes.lane_center_m(lane))
    t = ERROR_DT_S * np.arange(int(round(ERROR_HORIZON_S / ERROR_DT_S)) + 1)
    speed = max(ego.speed_mps, 0.0) if math.isfinite(ego.speed_mps) else 0.0
    s0 = ego.s_m if math.isfinite(ego.s_m) else 0.0
    s, v, a = braking_profile(np.array([s0, speed, 0.0]), t, braking_mps2)
    trajectory = PlannedTrajectory(t_s=t, s_m=s, d_m=np.full(t.size, centre), speed_mps=v,
                                   acceleration_mps2=a)
    return Decision(action="keep", target_lane_id=lane, trajectory=trajectory,
                    acceleration_mps2=-braking_mps2 if speed > 0 else 0.0, target_d_m=centre,
                    costs={"left": math.inf, "keep": math.inf, "right": math.inf},
                    solver_status={"keep": "planner error"}, fallback=True, error=reason)
