"""One seeded closed-loop episode -> one row of metrics.

The loop, every loop step (10 Hz):

    tracks   = perception.observe(road, ego, t)
    decision = planner.plan(Observation(ego, tracks, lanes, t[, true intents]))
    action   = driver.act(decision, ego)
    crashed, done = world.step(action)

With ``SimSettings.planner_hz`` below the loop's rate (e.g. 5 Hz, the MPC's own grid)
the planner is called every ``steps_per_plan`` steps only; the steps between follow
the last decision at its age (``driver.act(decision, ego, age_s)``: the plan's
acceleration profile and lateral path, :mod:`sims.drive`), while the sensor and
tracker keep running every step (``perception.advance``: the same scans, the same
10 Hz histories) and every step is scored. ``on_step`` is called at planner calls.

Metrics (SI units):

- collided: the ego crashed (highway-env's collision flag).
- ego_at_fault: the ego caused the collision. It did when the vehicle it hit
  was ahead of it (the ego rear-ended it) or when the ego was moving sideways
  faster than that vehicle at the moment of impact (the ego cut in / side-swiped).
  A vehicle running into the ego's rear while the ego holds its lane is not
  the ego's fault.
- mean_speed_mps, distance_m: over the episode (until the crash).
- lane_changes: times the lane under the ego's centre changed.
- min_ttc_s: smallest time to collision with a vehicle ahead overlapping the
  ego laterally and closing in (gap / closing speed), capped at TTC_CAP_S.
- rms_jerk_mps3: RMS of the second derivative of the ego's measured speed (its
  longitudinal jerk, from speed samples at the decision rate).
- jerk_p99_mps3: 99th percentile over all steps of |applied jerk|: the change, per
  decision period, of the acceleration highway-env's ego applied (its
  ``action["acceleration"]`` after each step, the commanded acceleration after the
  env's clipping: what the env gives, not a derivative of noisy speeds); the first
  sample is the acceleration before the first step. ``applied_jerk_mps3`` holds them.
- decision times: the wall time of every planner call.
- fallbacks: decisions that kept the lane and braked (nothing feasible, or an error);
  best_efforts: decisions with nothing feasible that drove the lane's least-violation
  plan instead (only the headway was short);
  planner_errors: those of them the planner made because it could not plan (an
  observation it could not act on, a failure inside it: ``Decision.error``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from planner.base import Planner
from planner.messages import Decision, EgoState, Observation
from sims.drive import ContinuousDriver, MetaDriver
from sims.env import HighwayWorld, SimSettings
from sims.perception import Perception
from sims.scenarios import Scenario

TTC_CAP_S = 99.0  # [s] "no conflict": TTCs beyond this are reported as this
LATERAL_FAULT_MARGIN_MPS = 0.2  # [m/s] the ego's extra lateral speed that makes a cut-in its fault

CSV_COLUMNS: tuple[str, ...] = (
    "planner", "scenario", "episode", "seed", "collided", "ego_at_fault", "crash_time_s",
    "steps", "duration_s", "mean_speed_mps", "distance_m", "lane_changes", "min_ttc_s",
    "rms_jerk_mps3", "decision_ms_p50", "decision_ms_p99", "fallbacks", "planner_errors",
    "wall_s", "jerk_p99_mps3", "best_efforts",
)
"""The CSV columns, in order; new ones go at the end (readers of older files index them)."""


@dataclass(frozen=True)
class EpisodeResult:
    """One episode's metrics; ``decision_ms`` holds every planner call's wall time [ms]."""

    planner: str
    scenario: str
    episode: int
    seed: int
    collided: bool
    ego_at_fault: bool
    crash_time_s: float
    steps: int
    duration_s: float
    mean_speed_mps: float
    distance_m: float
    lane_changes: int
    min_ttc_s: float
    rms_jerk_mps3: float
    decision_ms_p50: float
    decision_ms_p99: float
    fallbacks: int
    wall_s: float
    decision_ms: tuple[float, ...] = field(default=(), repr=False)
    planner_errors: int = 0
    """Decisions that were a fallback after a planner error (Decision.error)."""
    jerk_p99_mps3: float = float("nan")
    """99th percentile of |applied jerk| [m/s^3] over the episode's steps (NaN: not measured)."""
    applied_jerk_mps3: tuple[float, ...] = field(default=(), repr=False)
    """Every step's applied jerk [m/s^3] (the summary's percentile pools them)."""
    best_efforts: int = 0
    """Decisions with nothing feasible that drove the lane's least-violation plan
    (Decision.best_effort) instead of the fallback."""

    def row(self) -> dict[str, Any]:
        """The CSV row (every column but the raw decision times)."""
        values = asdict(self)
        return {k: values[k] for k in CSV_COLUMNS}

    def outcome(self) -> tuple[Any, ...]:
        """Everything but the wall-clock figures: equal for equal seeds."""
        values = self.row()
        return tuple(None if isinstance(values[k], float) and np.isnan(values[k]) else values[k]
                     for k in CSV_COLUMNS
                     if k not in ("wall_s", "decision_ms_p50", "decision_ms_p99"))


StepHook = Callable[[HighwayWorld, Observation, Decision], None]


def min_ttc(ego: EgoState, states: np.ndarray, lengths: np.ndarray, widths: np.ndarray) -> float:
    """Smallest time to collision [s] with the vehicles ahead that overlap the ego
    laterally and close in. states: (n, 4) in the TRACK_STATE layout."""
    if states.shape[0] == 0:
        return TTC_CAP_S
    closing = ego.speed_mps - states[:, 2]
    mask = ((states[:, 0] > ego.s_m) & (closing > 1e-6)
            & (np.abs(states[:, 1] - ego.d_m) < 0.5 * (widths + ego.width_m)))
    if not mask.any():
        return TTC_CAP_S
    # the gaps of the few vehicles that count only (every step scores the TTC)
    gap = states[mask, 0] - ego.s_m - 0.5 * (lengths[mask] + ego.length_m)
    return float(min(TTC_CAP_S, np.min(np.maximum(gap, 0.0) / closing[mask])))


TtcSample = tuple[EgoState, np.ndarray, np.ndarray, np.ndarray]
"""min_ttc's arguments at one instant: the ego, the others' states, lengths, widths."""


def min_ttc_over(samples: list[TtcSample]) -> float:
    """The smallest :func:`min_ttc` over many instants, in one pass: equal to
    ``min(min_ttc(*sample) for sample in samples)`` bit for bit (the same operations on
    the same numbers, and a minimum does not depend on the order), TTC_CAP_S without
    samples. The loop scores every step: a dozen numpy calls an episode, not a step."""
    if not samples:
        return TTC_CAP_S
    states = np.concatenate([sample[1] for sample in samples])
    if states.shape[0] == 0:
        return TTC_CAP_S
    lengths = np.concatenate([sample[2] for sample in samples])
    widths = np.concatenate([sample[3] for sample in samples])
    ego = np.repeat(np.array([(e.s_m, e.d_m, e.speed_mps, e.length_m, e.width_m)
                              for e, *_ in samples]),
                    [sample[1].shape[0] for sample in samples], axis=0)
    closing = ego[:, 2] - states[:, 2]
    mask = ((states[:, 0] > ego[:, 0]) & (closing > 1e-6)
            & (np.abs(states[:, 1] - ego[:, 1]) < 0.5 * (widths + ego[:, 4])))
    if not mask.any():
        return TTC_CAP_S
    gap = states[mask, 0] - ego[mask, 0] - 0.5 * (lengths[mask] + ego[mask, 3])
    return float(min(TTC_CAP_S, np.min(np.maximum(gap, 0.0) / closing[mask])))


def _collision_partner(world: HighwayWorld, crashed_before: set[int]) -> Any:
    ego = world.ego_vehicle
    partners = [v for i, v in enumerate(world.road.vehicles)
                if v is not ego and v.crashed and i not in crashed_before]
    partners += [o for o in getattr(world.road, "objects", []) if getattr(o, "crashed", False)]
    if not partners:
        return None
    return min(partners, key=lambda v: float(np.linalg.norm(v.position - ego.position)))


def ego_at_fault(ego_xy: np.ndarray, ego_velocity: np.ndarray, other_xy: np.ndarray,
                 other_velocity: np.ndarray) -> bool:
    """The fault rule of this module's docstring, on highway-env (x, y) states."""
    if other_xy[0] > ego_xy[0]:
        return True  # the ego ran into a vehicle ahead
    ego_lat, other_lat = abs(float(ego_velocity[1])), abs(float(other_velocity[1]))
    return ego_lat > other_lat + LATERAL_FAULT_MARGIN_MPS


def run_episode(
    planner: Planner,
    scenario: Scenario,
    seed: int,
    *,
    episode: int = 0,
    settings: SimSettings | None = None,
    sensing_source: str | None = None,
    oracle: bool = False,
    duration_s: float | None = None,
    world: HighwayWorld | None = None,
    on_step: StepHook | None = None,
) -> EpisodeResult:
    """Drive one episode of ``scenario`` with ``planner``; the same seed gives the same
    episode. oracle: hand the true intents to the planner. duration_s: shorten the
    episode below the scenario's. world: reuse an environment (rendering)."""
    settings = settings or SimSettings()
    world = world or HighwayWorld(scenario, settings)
    perception_settings = scenario.perception_settings()
    if sensing_source is not None:
        perception_settings = perception_settings.with_source(sensing_source)
    perception = Perception(perception_settings, world.lane_width_m)
    wall_start = time.perf_counter()
    world.reset(seed)
    perception.reset(int(np.random.default_rng([seed, 2]).integers(2**31)))
    planner.reset(world.lanes)
    horizon = world.duration_s if duration_s is None else min(duration_s, world.duration_s)
    if settings.action == "continuous":
        base_action = world.base.action_type
        driver: Any = ContinuousDriver(tuple(base_action.acceleration_range),
                                       tuple(base_action.steering_range), dt_s=settings.dt_s)
    else:
        driver = MetaDriver()

    dt = settings.dt_s
    steps_per_plan = settings.steps_per_plan
    decision: Decision | None = None
    ego = world.ego_state()
    start_s = ego.s_m
    speeds, lanes_seen = [ego.speed_mps], [ego.lane_id]
    ttc_samples: list[TtcSample] = []  # scored in one pass at the end (min_ttc_over)
    applied = [ego.acceleration_mps2]
    collided = at_fault = False
    crash_time = float("nan")
    fallbacks = planner_errors = best_efforts = 0
    steps = 0
    crashed_before = {i for i, v in enumerate(world.road.vehicles) if v.crashed}
    while steps * dt < horizon - 1e-9:
        t = steps * dt
        age = steps % steps_per_plan
        if age == 0:
            tracks = perception.observe(world.road, world.ego_vehicle, t)
        else:
            perception.advance(world.road, world.ego_vehicle, t)
        truth = perception.last_truth
        if truth is not None and steps:
            ttc_samples.append((ego, truth.states, truth.length_m, truth.width_m))
        if age == 0 or decision is None:
            intents = (perception.true_intents(world.road, tracks, world.styles, world.lanes)
                       if oracle else None)
            observation = Observation(ego=ego, tracks=tracks, lanes=world.lanes, time_s=t,
                                      intents=intents)
            decision = planner.plan(observation)
            fallbacks += int(decision.fallback)
            best_efforts += int(decision.best_effort)
            planner_errors += int(bool(decision.error))
            if on_step is not None:
                on_step(world, observation, decision)
        age_s = age * dt
        if settings.action == "continuous":
            action = driver.act(decision, ego, age_s)
        else:
            action = driver.act(decision, ego, world.ego_vehicle, age_s)
        crashed_before = {i for i, v in enumerate(world.road.vehicles) if v.crashed}
        crashed, done = world.step(action)
        steps += 1
        ego = world.ego_state()
        speeds.append(ego.speed_mps)
        applied.append(ego.acceleration_mps2)
        lanes_seen.append(ego.lane_id)
        if crashed or done:
            ttc_samples.append((ego, *_truth(world)))
        if crashed:
            collided = True
            crash_time = steps * dt
            partner = _collision_partner(world, crashed_before)
            at_fault = partner is not None and ego_at_fault(
                world.ego_vehicle.position, world.ego_vehicle.velocity, partner.position,
                getattr(partner, "velocity", np.zeros(2)))
            break
        if done:
            break
    episode_min_ttc = min_ttc_over(ttc_samples)
    wall = time.perf_counter() - wall_start

    speed = np.asarray(speeds)
    acceleration = np.diff(speed) / dt
    jerk = np.diff(acceleration) / dt
    applied_jerk = applied_jerk_mps3(np.asarray(applied), dt)
    times_ms = tuple(1000.0 * x for x in planner.decision_times_s)
    return EpisodeResult(
        planner=planner.name, scenario=scenario.name, episode=episode, seed=int(seed),
        collided=collided, ego_at_fault=at_fault, crash_time_s=crash_time, steps=steps,
        duration_s=steps * dt, mean_speed_mps=float(speed.mean()),
        distance_m=float(ego.s_m - start_s),
        lane_changes=int(np.count_nonzero(np.diff(np.asarray(lanes_seen)))),
        min_ttc_s=episode_min_ttc,
        rms_jerk_mps3=float(np.sqrt(np.mean(jerk**2))) if jerk.size else 0.0,
        decision_ms_p50=float(np.percentile(times_ms, 50)) if times_ms else 0.0,
        decision_ms_p99=float(np.percentile(times_ms, 99)) if times_ms else 0.0,
        fallbacks=fallbacks, wall_s=wall, decision_ms=times_ms, planner_errors=planner_errors,
        jerk_p99_mps3=jerk_percentile(applied_jerk, 99.0),
        applied_jerk_mps3=tuple(applied_jerk.tolist()),
        best_efforts=best_efforts,
    )


def applied_jerk_mps3(acceleration_mps2: np.ndarray, dt_s: float) -> np.ndarray:
    """The jerk [m/s^3] between consecutive applied accelerations (one per step)."""
    return np.diff(np.asarray(acceleration_mps2, dtype=float)) / dt_s


def jerk_percentile(jerk_mps3: np.ndarray | tuple[float, ...], q: float) -> float:
    """The q-th percentile of |jerk| [m/s^3]; NaN without samples."""
    values = np.abs(np.asarray(jerk_mps3, dtype=float))
    return float(np.percentile(values, q)) if values.size else float("nan")


def _truth(world: HighwayWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from predictors.tracking.highway_truth import true_states_from_road

    truth = true_states_from_road(world.road, world.ego_vehicle, world.lane_width_m)
    return truth.states, truth.length_m, truth.width_m
