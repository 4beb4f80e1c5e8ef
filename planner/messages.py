"""What goes into and comes out of a planner: frozen dataclasses, SI units, road
coordinates (see :mod:`predictors.road`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from predictors.messages import IntentDistribution, Track
from predictors.road import LaneLayout

MANEUVERS: tuple[str, str, str] = ("left", "keep", "right")
"""Candidate manoeuvres, in the same order as predictors.messages.INTENT_LABELS."""


@dataclass(frozen=True)
class EgoState:
    """The ego vehicle's own state (known exactly; it is our car)."""

    s_m: float
    d_m: float
    speed_mps: float
    lane_id: int
    acceleration_mps2: float = 0.0
    heading_rad: float = 0.0
    lateral_speed_mps: float = 0.0
    length_m: float = 5.0
    width_m: float = 2.0

    def __post_init__(self) -> None:
        values = (self.s_m, self.d_m, self.speed_mps, self.acceleration_mps2, self.heading_rad,
                  self.lateral_speed_mps, self.length_m, self.width_m)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"ego state contains NaN or infinite values: {self}")


@dataclass(frozen=True)
class Observation:
    """One planning step's input.

    tracks: tracked (or true) surrounding vehicles with covariances.
    intents: when given, the planner uses these intents instead of its own
        intent model (the oracle baseline hands in the true ones).
    """

    ego: EgoState
    tracks: tuple[Track, ...]
    lanes: LaneLayout
    time_s: float
    intents: dict[int, IntentDistribution] | None = None

    def __post_init__(self) -> None:
        self.lanes.check_lane(self.ego.lane_id)
        if not np.isfinite(self.time_s):
            raise ValueError(f"observation time must be finite, got {self.time_s}")


@dataclass(frozen=True)
class PlannedTrajectory:
    """The ego's planned motion: arrays of shape (n,), times from now [s]."""

    t_s: np.ndarray
    s_m: np.ndarray
    d_m: np.ndarray
    speed_mps: np.ndarray
    acceleration_mps2: np.ndarray


@dataclass(frozen=True)
class Decision:
    """A planner's answer for one step.

    action: one of MANEUVERS.
    acceleration_mps2, target_d_m: the first controls (longitudinal
        acceleration to apply now, lateral position to steer towards).
    costs: per manoeuvre, its cost; ``inf`` where infeasible or not offered.
    factors: per manoeuvre, the named factor values (incentive, safety,
        tolerance, ...).
    intents: per track, the intent the planner was given or predicted (model,
        traffic prior, or ``observation.intents``).
    mode_probabilities: per track, the (left, keep, right) weights its motion
        modes got in the chance constraints: ``intents`` after impossible modes
        are removed, begun lane changes raised and implausible cut-ins dropped.
    solver_status: per manoeuvre, the solver's status string.
    solve_time_s: wall time of the whole decision.
    fallback: no manoeuvre was feasible; the plan is keep lane and brake as
        hard as allowed.
    aborted: a lane change in progress was given up this step because it
        became unsafe.
    best_effort: no manoeuvre was feasible, and no car ahead needed more than comfort
        braking: the plan is either the lane's least-violation plan (only the headway
        and the spreads' margins short; no risk bound kept) or, when every manoeuvre
        met modes no plan can avoid, the one with the least risk bound (above the
        budget), not the fallback's braking.
    error: why the planner could not plan ("" when it did): an observation it
        cannot act on or a failure inside it. The decision is then a fallback
        (``fallback`` True): keep the lane and brake.
    lateral_delay_s: when the plan's lateral move towards ``target_lane_id`` starts [s
        from now]: 0 but for a gap candidate that first drops back behind or passes a car
        in the target lane (the trajectory holds the ego's d until then). A driver whose
        lane change steers at once (a meta-action one) waits that long.
    """

    action: str
    target_lane_id: int
    trajectory: PlannedTrajectory
    acceleration_mps2: float
    target_d_m: float
    costs: dict[str, float] = field(default_factory=dict)
    factors: dict[str, dict[str, float]] = field(default_factory=dict)
    intents: dict[int, IntentDistribution] = field(default_factory=dict)
    mode_probabilities: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    solver_status: dict[str, str] = field(default_factory=dict)
    solve_time_s: float = 0.0
    fallback: bool = False
    aborted: bool = False
    best_effort: bool = False
    error: str = ""
    lateral_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if self.action not in MANEUVERS:
            raise ValueError(f"unknown action {self.action!r}; expected one of {MANEUVERS}")
        if not 0.0 <= self.lateral_delay_s < math.inf:
            raise ValueError(f"Decision.lateral_delay_s must be finite and >= 0, got "
                             f"{self.lateral_delay_s}")
