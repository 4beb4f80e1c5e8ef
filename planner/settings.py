"""Typed planner settings, loaded from YAML in ``configs/planner/``.

Every settings class is a frozen dataclass whose ``from_dict`` rejects unknown
keys by name, so a misspelt YAML key is an error instead of a silent default.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml

from predictors.intent import SA_LSTM_PRECISIONS
from predictors.settings import reject_unknown_keys

T = TypeVar("T")

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[1] / "configs" / "planner" / "default.yaml"
MAX_HORIZON_S = 30.0  # [s] longest MPC horizon: far beyond any lane change (4-6 s), and the
# QP is built dense, (5N)^2 entries, so an absurd horizon would exhaust memory
MAX_HORIZON_STEPS = 150  # [-] 30 s at the default 0.2 s step
MAX_OSQP_ITER = 10_000_000  # [-] an iteration cap beyond this is a typo, not a setting
SECTIONS: dict[str, str] = {
    "MPCSettings": "mpc", "MotionSettings": "motion", "ChanceSettings": "chance",
    "InteractionSettings": "interaction", "DecisionSettings": "decision",
    "IntentSettings": "intent", "ContingencySettings": "contingency"}
"""YAML section of each settings class, for error messages."""


def check_numbers(settings: object, positive: tuple[str, ...] = (),
                  whole: tuple[str, ...] = ()) -> None:
    """Every number of a settings dataclass is finite and non-negative (they are all
    magnitudes: speeds, gaps, times, weights, probabilities), the ``positive`` ones
    above 0, the ``whole`` ones ints (counts; a bool is not one); ValueError naming the
    key, e.g. ``mpc.min_gap_m``, and the value."""
    where = SECTIONS.get(type(settings).__name__, type(settings).__name__)
    for name in whole:
        value = getattr(settings, name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}.{name}: expected a whole number, got {value!r}")
    for f in dataclasses.fields(settings):  # type: ignore[arg-type]
        value = getattr(settings, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if not math.isfinite(value):
            raise ValueError(f"{where}.{f.name}: expected a finite number, got {value}")
        if value < 0 or (f.name in positive and value == 0):
            kind = "positive" if f.name in positive else "non-negative"
            raise ValueError(f"{where}.{f.name}: expected a {kind} number, got {value}")


def _from_dict(cls: type[T], data: object, where: str) -> T:
    """Build dataclass ``cls`` from ``data``; nested dataclass fields recurse."""
    values = reject_unknown_keys(cls, data, where)
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        hint = hints[name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            kwargs[name] = _from_dict(hint, value, f"{where}.{name}")
            continue
        numeric = isinstance(value, int | float) and not isinstance(value, bool)
        if hint is float and numeric:
            kwargs[name] = float(value)
        elif (hint is int and isinstance(value, int) and not isinstance(value, bool)) or (
            hint is bool and isinstance(value, bool)) or (hint is str and isinstance(value, str)):
            kwargs[name] = value
        else:
            expected = getattr(hint, "__name__", str(hint))
            raise ValueError(f"{where}.{name}: expected {expected}, got {value!r}")
    return cls(**kwargs)


@dataclass(frozen=True)
class MPCSettings:
    """Longitudinal chance-constrained MPC (one per candidate manoeuvre)."""

    dt_s: float = 0.2  # [s] step of the prediction grid
    horizon_steps: int = 25  # [-] 25 x 0.2 s = 5 s, longer than one lane change
    desired_speed_mps: float = 30.0  # [m/s] the ego's cruise speed (highway-env's top speed)
    max_speed_mps: float = 40.0  # [m/s] hard speed cap
    max_acceleration_mps2: float = 2.0  # [m/s^2] comfortable engine limit
    max_braking_mps2: float = 6.0  # [m/s^2] strongest braking a plan may use
    emergency_braking_mps2: float = 8.0  # [m/s^2] the fallback's braking when max_braking
    # would hit the car ahead: a full emergency stop on dry road (~0.8 g)
    max_jerk_mps3: float = 5.0  # [m/s^3] jerk limit, both signs
    weight_speed: float = 1.0  # cost per (m/s)^2 of speed error per step
    weight_terminal_speed: float = 10.0  # cost per (m/s)^2 at the last step: lane value beyond N
    weight_acceleration: float = 0.5  # cost per (m/s^2)^2 per step (comfort)
    weight_jerk: float = 0.2  # cost per (m/s^3)^2 per step (comfort)
    weight_headway_slack: float = 2.0  # cost per m^2 of missing comfort headway per step
    min_gap_m: float = 2.0  # [m] bumper-to-bumper standstill gap that is never violated
    min_time_headway_s: float = 0.4  # [s] hard headway on top of min_gap_m (reaction time)
    comfort_time_headway_s: float = 1.0  # [s] soft headway (slack-penalised); ACC time
    # gaps are 0.8-2.2 s (ISO 15622: shortest setting >= 0.8 s); 1.2 s cost 1-2 % of speed
    follower_time_headway_s: float = 0.4  # [s] hard headway the target-lane follower needs
    # Exact (L1) penalty of the slacks of the hard leader, follower and terminal constraints,
    # per m of violation per step: it leaves the slacks at exactly 0 whenever the hard problem
    # is feasible iff it exceeds those rows' Lagrange multipliers, the cost's value of one more
    # metre of room. A metre at step N lets v_N rise by 1 / min_time_headway_s = 2.5 m/s, worth
    # at most 2 (weight_speed + weight_terminal_speed) max_speed = 880 per m/s: ~2200 per m.
    # Measured on the planner bench's 1470 feasible solves: p99 266, max 1262. 3000 is above
    # both; much larger weights cost OSQP iterations (ADMM is not scale invariant).
    weight_violation: float = 3000.0
    weight_violation_quadratic: float = 100.0  # per m^2 of slack: curvature for OSQP (it
    # halves the iterations against a purely linear one); its gradient is 0 at zero slack,
    # so the penalty stays exact
    feasibility_tolerance_m: float = 0.05  # [m] slack up to this still counts as feasible
    osqp_max_iter: int = 200  # unconverged at 200 -> the iterate's jerks are rolled out and
    # that plan is judged (cold starts get twice this); planner-bench feasible solves converge
    # in 40 (median) to 60 (p90) iterations, 0.1 % run to the cap
    osqp_eps: float = 1e-4
    give_up_violation_m: float = 2.0
    """[m] a solve whose best effort nobody asked for (a lane change or gap ranked only if
    feasible) is given up after 50 iterations (planner.mpc.GIVE_UP_CHECK_ITER) when its plan
    still breaks a hard constraint by more than this. Carried on instead, none of 420 such
    solves ended feasible (the planner bench and 20 closed-loop episodes on each of five
    settings; the closest ended 0.43 m short), while at 1 m 18 of 650 did. One given up in
    error drops a lane change for a decision: the ego keeps its lane. A large value (1e9)
    never gives up. BENCHMARKS.md, "Issue 15: intents at the MPC's 5 Hz and hopeless solves
    given up (session 14)"."""

    def __post_init__(self) -> None:
        check_numbers(self, positive=("dt_s", "horizon_steps", "desired_speed_mps",
                                      "max_speed_mps", "osqp_max_iter", "osqp_eps",
                                      "weight_violation", "feasibility_tolerance_m",
                                      "give_up_violation_m"))
        if self.horizon_steps > MAX_HORIZON_STEPS or (
                self.dt_s * self.horizon_steps > MAX_HORIZON_S + 1e-9):
            raise ValueError(
                f"mpc.horizon_steps: {self.horizon_steps} steps of {self.dt_s} s "
                f"({self.dt_s * self.horizon_steps:g} s) is beyond the longest horizon, "
                f"{MAX_HORIZON_STEPS} steps and {MAX_HORIZON_S:g} s")
        if self.desired_speed_mps > self.max_speed_mps:
            raise ValueError(f"mpc.desired_speed_mps ({self.desired_speed_mps}) must not "
                             f"exceed mpc.max_speed_mps ({self.max_speed_mps})")
        if self.osqp_max_iter > MAX_OSQP_ITER or not self.osqp_eps < 1.0:
            raise ValueError(f"mpc.osqp_max_iter must lie in [1, {MAX_OSQP_ITER}] and "
                             f"mpc.osqp_eps in (0, 1), got {self.osqp_max_iter} and "
                             f"{self.osqp_eps}")
        if self.dt_s * self.horizon_steps < 4.0 - 1e-9:
            raise ValueError(
                f"MPCSettings: horizon {self.dt_s * self.horizon_steps:.2f} s is shorter "
                "than the 4 s a lane change needs"
            )
        if min(self.max_acceleration_mps2, self.max_braking_mps2, self.max_jerk_mps3) <= 0:
            raise ValueError("MPCSettings: acceleration, braking and jerk limits must be positive")
        if not self.emergency_braking_mps2 >= self.max_braking_mps2:
            raise ValueError(f"MPCSettings: emergency_braking_mps2 "
                             f"({self.emergency_braking_mps2}) must be at least "
                             f"max_braking_mps2 ({self.max_braking_mps2})")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> MPCSettings:
        return _from_dict(cls, data, "mpc")


@dataclass(frozen=True)
class MotionSettings:
    """How the others' motion is predicted per intent mode."""

    lane_change_duration_s: float = 4.0  # [s] typical human lane change (NGSIM medians 4-5 s)
    # [rad] steepest heading of a lane change: a car's lateral speed is at most its speed
    # times tan of this, so slow cars change lanes slowly and stopped (crashed) ones not at
    # all; pi/4 is the clip of highway-env's lane-change controller (real drivers: < 0.1)
    max_lane_change_heading_rad: float = 0.785
    # [m/s^2] std of the others' unknown acceleration, held over the horizon (planner.risk):
    # fitted to the 5-s constant-velocity error of highway-env's recorded traffic (4.3 m:
    # 0.35); real US-101 drivers in congestion give 7.9 m (0.63). Their errors grow like
    # t^1.5 (white noise); one constant acceleration fits 5 s and over-states 1-2 s less.
    acceleration_std_mps2: float = 0.35
    lateral_noise_mps: float = 0.15  # [m/s] lateral speed std growing the lateral spread
    max_lateral_std_m: float = 0.5  # [m] within one mode a car stays in its lane; leaving
    # it is another mode, so the lateral spread of a mode saturates
    sensing_range_m: float = 150.0  # [m] vehicles farther than this are ignored
    free_gap_m: float = 150.0  # [m] gap assumed when a lane has no vehicle ahead

    def __post_init__(self) -> None:
        check_numbers(self, positive=("lane_change_duration_s", "sensing_range_m",
                                      "free_gap_m"))
        if not 0.0 < self.max_lane_change_heading_rad < math.pi / 2:
            raise ValueError("MotionSettings.max_lane_change_heading_rad must lie in "
                             f"(0, pi/2), got {self.max_lane_change_heading_rad}")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> MotionSettings:
        return _from_dict(cls, data, "motion")


@dataclass(frozen=True)
class ChanceSettings:
    """Chance-constraint risk budget."""

    risk_budget: float = 0.05  # [-] P(any gap violation over the whole plan) <= this, per
    # manoeuvre, under the planner's predictive model (planner.risk)
    mode_probability_floor: float = 0.02  # [-] modes below may go unconstrained, their mass
    # charged in full...
    drop_share: float = 0.5  # [-] ...while everything charged stays within this share of
    # the budget (the rest tightens the constraints that are kept)
    lateral_margin_m: float = 0.3  # [m] extra lateral clearance before two cars "overlap"

    def __post_init__(self) -> None:
        check_numbers(self)
        if not 0.0 < self.risk_budget < 0.5:
            raise ValueError(f"ChanceSettings.risk_budget must lie in (0, 0.5), got "
                             f"{self.risk_budget}")
        if not 0.0 <= self.mode_probability_floor < 1.0:
            raise ValueError("ChanceSettings.mode_probability_floor must lie in [0, 1)")
        if not 0.0 <= self.drop_share <= 1.0:
            raise ValueError(f"chance.drop_share must lie in [0, 1], got {self.drop_share}")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> ChanceSettings:
        return _from_dict(cls, data, "chance")


@dataclass(frozen=True)
class InteractionSettings:
    """The target-lane follower's best response (Stackelberg, ego leads)."""

    enabled: bool = True
    reaction_time_s: float = 0.8  # [s] before a human follower reacts to the ego's move
    comfort_braking_mps2: float = 2.0  # [m/s^2] the most a yielding follower brakes
    aggressive_acceleration_mps2: float = 1.0  # [m/s^2] an aggressive follower closing the gap
    style_margin: float = 0.5  # [-] added to the style estimate: unknown (0.5) never yields
    desired_gap_m: float = 2.0  # [m] standstill gap the follower wants
    desired_time_headway_s: float = 1.0  # [s] headway the follower wants behind the ego
    acceleration_scale_mps2: float = 1.0  # [m/s^2] normaliser of the follower's effort cost
    gap_scale_m: float = 5.0  # [m] normaliser of the follower's gap-shortfall cost
    consistency_mps2: float = 0.05  # [m/s^2] the follower's best response to the returned
    # plan is within this of the response the plan assumed (a Stackelberg equilibrium)
    max_game_solves: int = 6  # [-] MPC solves spent looking for it per candidate

    def __post_init__(self) -> None:
        check_numbers(self, positive=("acceleration_scale_mps2", "gap_scale_m",
                                      "consistency_mps2", "max_game_solves"))

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> InteractionSettings:
        return _from_dict(cls, data, "interaction")


@dataclass(frozen=True)
class DecisionSettings:
    """Ranking of feasible manoeuvres and commitment."""

    cost_scale: float = 600.0  # [-] MPC cost divided by this before ranking
    lane_change_penalty: float = 0.3  # [-] a lane change must beat keep by this much
    weight_incentive: float = 1.0
    weight_safety: float = 1.0
    weight_tolerance: float = 0.3
    time_headway_s: float = 1.5  # [s] t_h of the tolerance factor (eq. 5)
    speed_scale_mps: float = 5.0  # [m/s] normaliser of speed differences in the factors
    gap_scale_m: float = 30.0  # [m] normaliser of distances in the factors
    hysteresis: float = 0.2  # [-] a new target must beat the committed one by this much
    min_dwell_s: float = 2.0  # [s] no new lane change within this time after one ends
    lane_tolerance_m: float = 0.3  # [m] |d - lane centre| below which the ego is "in" a lane
    gap_candidates: bool = True  # a lane change also tries the gap behind the target lane's
    # nearest car behind or alongside (dropping back first) and the gap ahead of its nearest
    # slower car ahead (passing it first); false: only the gap where the ego is
    replan_period_s: float = 0.1  # [s] the loop's period (10 Hz): the command is the plan's
    # acceleration this far ahead, so the applied jerk is the plan's (its grid is 0.2 s)
    alternatives_every: int = 2
    """The committed manoeuvre is planned at every decision, each of the others (the
    alternatives) at every ``alternatives_every``-th, taking turns: 2 plans one of two
    alternatives a decision. An alternative in contention (its last score within
    lane_change_penalty + hysteresis of the committed one's) is planned every time; none
    is left out during a lane change or after a decision without a committed plan; and
    when the committed plan fails or another beats it, the rest are planned at once (a
    change of plan is chosen with every manoeuvre planned). 1: every manoeuvre at every
    decision (the default until session 13; BENCHMARKS.md compares the two)."""

    def __post_init__(self) -> None:
        check_numbers(self, positive=("cost_scale", "speed_scale_mps", "gap_scale_m",
                                      "replan_period_s", "alternatives_every"),
                      whole=("alternatives_every",))

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> DecisionSettings:
        return _from_dict(cls, data, "decision")


@dataclass(frozen=True)
class IntentSettings:
    """How the intent model's probabilities enter the planner (observation intents,
    e.g. the oracle's, are used as given)."""

    keep_prior: float = 0.97  # [-] P(keep) of a traffic row: the recorded label frequency
    # (predictors/data/highway_recorder.py, nominal: 96.9 % keep, 1.4 % left, 1.7 % right;
    # the shipped model's every-step validation rows: 96.7 %). The intent of a track the
    # model is not asked about or has too short a history for; for an uncalibrated model
    # also the prior its balanced posteriors are re-weighted to. A calibrated model's
    # probabilities are used as they are: its fitted class offsets hold the prior.
    reachable_only: bool = True
    """Ask the model only about vehicles that can reach the ego within the horizon
    (planner.risk.can_reach_ego); the others get the prior and are charged
    planner.risk.SCREEN_RISK per mode. False: every vehicle in sensing range is predicted and
    shares the budget."""
    begun_lateral_speed_mps: float = 0.5  # [m/s] lateral speed towards the next lane (or
    # from a ramp onto the road): the lane change has begun...
    begun_probability: float = 0.5  # [-] ...and its mode gets at least this probability
    # (the traffic prior, calibrated or re-weighted, and the ramp prior would otherwise
    # all but drop it)
    refresh_decisions: int = 2
    """[-] the model's intents of the tracks already predicted are recomputed, all together,
    at every refresh_decisions-th decision (every plan() call counts), and at any decision
    at which they would be refresh_period_s old (1: at every decision). Between refreshes a
    track keeps the model's last intent, a track new to the asked set (or whose history has
    just grown long enough) is predicted at once, and a lane change under way gets its begun
    probability from the current state (begun_probability). With 2 and 0.4 s the model runs
    every other decision at the loop's 10 Hz (every 0.2 s) and at 5 Hz (every 0.4 s: the
    rate the alternatives are planned at, decision.alternatives_every), at every decision
    from 2.5 Hz down; in between (e.g. 4 Hz) every other one, never used 0.3 s old. A
    LearnedIntentModel refreshes the driving styles every fifth call. BENCHMARKS.md, "Issue
    15: the intents at every other decision (session 15)"."""
    refresh_period_s: float = 0.4
    """[s] the held intents' age limit: a decision at which they would be this old
    (planner.intents.REFRESH_EARLY_FRACTION early: 0.3 s with 0.4) refreshes them, whatever
    refresh_decisions says; 0: every decision."""
    model_precision: str = "int8"
    """The arithmetic of the shipped intent model when the loop builds it (sims,
    ``lanechange bench``): "int8" (predictors.intent.SA_LSTM_PRECISIONS: the SA-LSTM's
    LSTM in 8-bit integers, faster, probabilities within a few hundredths of float32's),
    or "float32". A model handed to HybridPlanner keeps its own."""

    def __post_init__(self) -> None:
        check_numbers(self, positive=("refresh_decisions",), whole=("refresh_decisions",))
        if not 0.0 < self.keep_prior < 1.0:
            raise ValueError(f"IntentSettings.keep_prior must lie in (0, 1), got "
                             f"{self.keep_prior}")
        if self.model_precision not in SA_LSTM_PRECISIONS:
            raise ValueError(f"intent.model_precision: expected one of "
                             f"{', '.join(SA_LSTM_PRECISIONS)}, got {self.model_precision!r}")
        if not 0.0 <= self.begun_probability <= 1.0:
            raise ValueError(f"IntentSettings.begun_probability must lie in [0, 1], got "
                             f"{self.begun_probability}")
        if not self.begun_lateral_speed_mps > 0.0:
            raise ValueError("IntentSettings.begun_lateral_speed_mps must be positive, got "
                             f"{self.begun_lateral_speed_mps}")

    @property
    def prior(self) -> tuple[float, float, float]:
        """(left, keep, right) prior; the two lane changes share the rest equally."""
        side = 0.5 * (1.0 - self.keep_prior)
        return (side, self.keep_prior, side)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> IntentSettings:
        return _from_dict(cls, data, "intent")


@dataclass(frozen=True)
class LateralSettings:
    """The ego's lateral MPC (planner.lateral; one instance per lane-change candidate)."""

    enabled: bool = True  # false: the ego's lane change is a fixed-duration quintic
    # (motion.lane_change_duration_s), whatever its speed

    dt_s: float = 0.2  # [s] grid step: the longitudinal MPC's, so speeds line up
    horizon_steps: int = 25  # [-] 5 s, the longitudinal MPC's horizon
    # [rad] steepest heading to the road: real highway lane changes stay below 0.1 rad,
    # this binds only at low speed (lateral speed <= v sin(psi_max): 1.1 m/s at 3 m/s),
    # where pulling out of a queue takes headings of 0.3-0.4 rad
    max_heading_rad: float = math.pi / 8
    max_lateral_acceleration_mps2: float = 3.0  # [m/s^2] v^2 kappa: firm but comfortable
    # (comfort studies put everyday driving below 2-3 m/s^2; a lane change needs ~1.5)
    max_lateral_jerk_mps3: float = 5.0  # [m/s^3] v^2 kappa_dot: the comfort jerk bound
    max_curvature_1pm: float = 0.2  # [1/m] a car's tightest turn (5 m radius)
    max_curvature_rate_1pms: float = 0.2  # [1/(m s)] steering-wheel speed: ~0.5 rad/s at the
    # road wheels over a 2.7 m wheelbase; binds below ~5 m/s, the jerk bound above
    weight_offset: float = 1.0  # cost per m^2 of distance to the target centre per step
    weight_lateral_speed: float = 1.0  # cost per (m/s)^2 of v psi per step: the damping
    # (with the acceleration and jerk terms the cost is the same at every speed, in
    # lateral units, so the move's shape does not change until a limit binds)
    weight_heading: float = 0.1  # cost per rad^2 per step: aligned at standstill too
    weight_lateral_acceleration: float = 0.5  # cost per (m/s^2)^2 per step (comfort)
    weight_lateral_jerk: float = 0.1  # cost per (m/s^3)^2 per step (comfort)
    weight_curvature: float = 10.0  # cost per (1/m)^2 per step: keeps the wheel straight
    # at standstill, where the acceleration terms vanish (negligible at speed: kappa ~ 1e-3);
    # with 1 instead, plans that brake to a stop took OSQP up to 400 iterations (p99 175
    # over the bench's starts), with 10 at most 80 (p99 55)
    weight_curvature_rate: float = 10.0  # cost per (1/(m s))^2 per step, likewise
    weight_terminal_offset: float = 20.0  # cost per m^2 at the last step: in the lane
    weight_terminal_heading: float = 50.0  # cost per rad^2 at the last step: aligned (a
    # plan that stops mid-move cannot turn back straight; 200 fought that for 400 iterations)
    weight_slack_linear: float = 100.0  # cost per m (rad) of a soft limit broken per step:
    # an exact penalty (above the limits' multipliers on the bench's starts, so they hold
    # where they can); 1000 cost OSQP twice the iterations on starts that must break them
    weight_slack_quadratic: float = 100.0  # cost per m^2 (rad^2), for a unique solution
    # [-] the cost tracks this share of the fastest lateral move the limits allow (see
    # reachable_reference): a reserve for the controller's tracking error, and with it
    # the low-speed QPs, where every limit binds, converge in 20 iterations, not 200+
    reference_reach_fraction: float = 0.8
    arrival_tolerance_m: float = 0.1  # [m] |d - target| within this from then on: arrived
    # [m] a solve re-linearises around its own result while the QP's d is off the
    # nonlinear model by more than this (a cold start from a poor guess: up to 0.25 m
    # at 3 m/s; a warm one: under 1 cm, one round)...
    rti_tolerance_m: float = 0.05
    max_rti_iterations: int = 3  # [-] ...up to this many rounds (a QP each)
    osqp_eps: float = 1e-4  # [-] the QP holds curvatures scaled to lateral accelerations
    osqp_max_iter: int = 400

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> LateralSettings:
        """From a YAML mapping; an unknown key is an error naming it."""
        return _from_dict(cls, data, "lateral")

    def __post_init__(self) -> None:
        check_numbers(self, positive=(
            "dt_s", "horizon_steps", "max_heading_rad", "max_lateral_acceleration_mps2",
            "max_lateral_jerk_mps3", "max_curvature_1pm", "max_curvature_rate_1pms",
            "weight_offset", "weight_terminal_offset", "weight_slack_linear",
            "weight_curvature", "weight_curvature_rate", "arrival_tolerance_m", "osqp_eps",
            "reference_reach_fraction", "rti_tolerance_m", "max_rti_iterations",
            "osqp_max_iter"))
        if not self.max_heading_rad < math.pi / 2:
            raise ValueError(f"LateralSettings.max_heading_rad must lie in (0, pi/2), got "
                             f"{self.max_heading_rad}")
        if self.horizon_steps > 150 or self.dt_s * self.horizon_steps > 30.0 + 1e-9:
            raise ValueError(f"LateralSettings.horizon_steps: {self.horizon_steps} steps of "
                             f"{self.dt_s} s is beyond the longest horizon (150 steps, 30 s)")
        if not self.reference_reach_fraction <= 1.0:
            raise ValueError("LateralSettings.reference_reach_fraction must lie in (0, 1], got "
                             f"{self.reference_reach_fraction}")
        if not self.osqp_eps < 1.0:
            raise ValueError(f"LateralSettings.osqp_eps must lie in (0, 1), got "
                             f"{self.osqp_eps}")


@dataclass(frozen=True)
class ContingencySettings:
    """Unlikely cut-ins handled by a braking branch instead of the plan itself
    (planner.contingency): a plan need not respect a car's lane change into its path
    beyond the moment the move would show when it can still brake behind it then."""

    enabled: bool = False  # off by default: on 100 DiLu density-3 episodes it bought no
    # speed (-0.5 %, 95 % CI [-3.8, +2.2]) and raised the applied jerk's p99 (BENCHMARKS.md)
    max_probability: float = 0.2  # [-] cut-in modes less likely than this and than
    # intent.begun_probability are candidates (a move that shows gets that probability, so
    # the plan itself respects it; begun_probability 0 turns the branches off)
    detection_delay_s: float = 0.3  # [s] from the mode's lateral speed passing
    # intent.begun_lateral_speed_mps to the ego's first braking command: one replan period
    # (0.1 s) and the tracker's lag on the lateral speed

    def __post_init__(self) -> None:
        check_numbers(self)
        if not 0.0 <= self.max_probability < 1.0:
            raise ValueError("contingency.max_probability must lie in [0, 1), got "
                             f"{self.max_probability}")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> ContingencySettings:
        return _from_dict(cls, data, "contingency")


@dataclass(frozen=True)
class PlannerSettings:
    """Everything the hybrid planner needs, grouped by component."""

    mpc: MPCSettings = field(default_factory=MPCSettings)
    motion: MotionSettings = field(default_factory=MotionSettings)
    chance: ChanceSettings = field(default_factory=ChanceSettings)
    interaction: InteractionSettings = field(default_factory=InteractionSettings)
    decision: DecisionSettings = field(default_factory=DecisionSettings)
    intent: IntentSettings = field(default_factory=IntentSettings)
    lateral: LateralSettings = field(default_factory=LateralSettings)
    contingency: ContingencySettings = field(default_factory=ContingencySettings)

    def __post_init__(self) -> None:
        grid = (self.lateral.dt_s, self.lateral.horizon_steps)
        if grid == (LateralSettings.dt_s, LateralSettings.horizon_steps):
            # not set in the lateral section: it follows the MPC's grid
            object.__setattr__(self, "lateral", dataclasses.replace(
                self.lateral, dt_s=self.mpc.dt_s, horizon_steps=self.mpc.horizon_steps))
        elif grid != (self.mpc.dt_s, self.mpc.horizon_steps):
            raise ValueError(
                f"lateral.dt_s / lateral.horizon_steps ({self.lateral.dt_s}, "
                f"{self.lateral.horizon_steps}) must equal mpc.dt_s / mpc.horizon_steps "
                f"({self.mpc.dt_s}, {self.mpc.horizon_steps}): the two plans share a grid")

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> PlannerSettings:
        return _from_dict(cls, data, "planner")

    @classmethod
    def from_yaml(cls, path: str | Path = DEFAULT_CONFIG_PATH) -> PlannerSettings:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"planner config {path} does not exist")
        with path.open() as handle:
            try:
                data = yaml.safe_load(handle)
            except yaml.YAMLError as error:
                raise ValueError(f"{path} is not valid YAML: {' '.join(str(error).split())}"
                                 ) from None
        try:
            return cls.from_dict(data)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
