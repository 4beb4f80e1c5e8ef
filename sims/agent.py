"""The planner as an agent in a highway-env user's own loop.

    env = gym.make("highway-fast-v0")
    agent = PlannerAgent(env)          # reads the env's observation and action config
    obs, info = env.reset(seed=0); agent.reset()
    obs, reward, done, truncated, info = env.step(agent.act(obs))

What the agent reads, and nothing else:

- ``env.unwrapped.config`` once, at construction: ``observation`` (a
  ``Kinematics`` observation: features, vehicles_count, features_range, absolute,
  normalize, clip, order, see_behind), ``action`` (``DiscreteMetaAction``:
  longitudinal, lateral, target_speeds; ``ContinuousAction``: acceleration_range,
  steering_range, longitudinal, lateral, dynamical), ``policy_frequency`` (the
  decision period) and ``lanes_count``;
- the road geometry that config implies: highway-env's straight road of
  ``lanes_count`` lanes of ``StraightLane.DEFAULT_WIDTH`` (4 m) along +x, lane 0
  (the leftmost) centred on y = 0, so road coordinates are ``s = x`` and
  ``d = y + 2 m`` (:mod:`predictors.tracking.highway_truth`); and highway-env's
  constants behind the default features_range (``Vehicle.MAX_SPEED``,
  ``AbstractLane.DEFAULT_WIDTH``) and the vehicle size (``Vehicle.LENGTH``,
  ``Vehicle.WIDTH``) every observed row is given;
- then only the observation array handed to :meth:`PlannerAgent.act`: never
  ``env.unwrapped.road``, its vehicles or the ego vehicle.

How a Kinematics observation is read (highway-env's ``KinematicObservation``):
row 0 is the ego, always in absolute coordinates; the other rows are the nearest
vehicles (ahead only, and those less than two car lengths behind, unless
``see_behind``), relative to the ego unless ``absolute``, sorted by distance or
shuffled, padded with rows of zeros; with ``normalize`` every feature named in
``features_range`` (default: x +-5 MAX_SPEED, y +-4 m x lanes_count, vx and vy
+-2 MAX_SPEED) is mapped linearly onto [-1, 1] and, with ``clip``, clipped there.
A clipped value (at +-1) says only "beyond the range": such a row is dropped; a
clipped ego x (past 200 m by default) is replaced by dead reckoning from the
observed speed (relative rows still place the others exactly), and in an
absolute observation, where nothing can then be placed, it is an error. Without
``presence`` a row of zeros is an empty row (a real vehicle would sit exactly on
the ego).

The rows are detections for the project's :class:`Tracker` (exact detections:
small measurement noise, confirmed on the first hit, coasted ``coast_s`` when a
vehicle drops out of the observed set), whose tracks go to the planner. At a
decision period other than 0.1 s the tracks' histories (and the ego's, inside
the intent model) are resampled to the 10 Hz rows the intent model was trained
on.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.base import Planner
from planner.messages import Decision, EgoState, Observation
from planner.settings import PlannerSettings
from predictors.messages import IntentDistribution, Track
from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout
from predictors.tracking.tracker import Tracker, TrackerSettings
from sims.drive import ContinuousDriver, LateralControllerSettings, lane_change_due

OBSERVATION_TYPE = "Kinematics"
ACTION_TYPES: tuple[str, str] = ("DiscreteMetaAction", "ContinuousAction")
POSITION_FEATURES: tuple[str, ...] = ("x", "y", "vx", "vy")
"""The Kinematics features the agent cannot do without."""
HISTORY_RATE_HZ = 10.0  # [Hz] the rows the intent model was trained on
SATURATION_TOLERANCE = 1e-6  # a normalised value this close to +-1 was clipped (float32)
PROVISIONAL_ID_BASE = 1_000_000  # ids of the rows the tracker has not confirmed yet
DEFAULT_COAST_S = 2.0  # [s] how long a vehicle that left the observed set is kept
DEFAULT_TRACKER = TrackerSettings(
    # The observation is exact up to float32 rounding: small measurement noise, and one
    # hit confirms (there are no false alarms to weed out).
    s_std_m=0.1, d_std_m=0.05, s_dot_std_mps=0.1, d_dot_std_mps=0.05, confirm_hits=1,
    tentative_delete_misses=1,
)


# -- the observation layout ---------------------------------------------------
@dataclass(frozen=True)
class KinematicsLayout:
    """How an env's Kinematics observation is laid out (its ``observation`` config).

    features_range: the [min, max] each normalised feature was mapped from (empty
    without ``normalize``); highway-env's defaults when the config has none.
    """

    features: tuple[str, ...]
    vehicles_count: int
    features_range: Mapping[str, tuple[float, float]]
    absolute: bool = False
    normalize: bool = True
    clip: bool = True
    see_behind: bool = False
    order: str = "sorted"

    @classmethod
    def from_config(cls, config: Mapping[str, Any], lanes_count: int) -> KinematicsLayout:
        """From ``env.unwrapped.config["observation"]``; anything but a Kinematics
        observation with x, y, vx and vy is a ValueError naming what is wrong."""
        kind = config.get("type")
        if kind != OBSERVATION_TYPE:
            raise ValueError(
                f"PlannerAgent reads a {OBSERVATION_TYPE!r} observation, this env's observation "
                f"type is {kind!r} (config['observation']['type']); configure "
                f"{{'observation': {{'type': 'Kinematics'}}}} before env.reset()")
        from highway_env.envs.common.observation import KinematicObservation

        features = tuple(config.get("features") or KinematicObservation.FEATURES)
        missing = [f for f in POSITION_FEATURES if f not in features]
        if missing:
            raise ValueError(f"PlannerAgent needs the Kinematics features {list(POSITION_FEATURES)}"
                             f"; config['observation']['features'] lacks {missing}")
        order = str(config.get("order", "sorted"))
        if order not in ("sorted", "shuffled"):
            raise ValueError(f"unknown Kinematics order {order!r} (sorted or shuffled)")
        normalize = bool(config.get("normalize", True))
        ranges: dict[str, tuple[float, float]] = {}
        if normalize:
            given = config.get("features_range") or default_features_range(lanes_count)
            for name, bounds in given.items():
                low, high = (float(b) for b in bounds)
                if not high > low:
                    raise ValueError(f"features_range[{name!r}] must be [min, max] with max > "
                                     f"min, got {list(bounds)}")
                ranges[str(name)] = (low, high)
        count = int(config.get("vehicles_count", 5))
        if count < 1:
            raise ValueError(f"Kinematics vehicles_count must be at least 1, got {count}")
        return cls(features=features, vehicles_count=count, features_range=ranges,
                   absolute=bool(config.get("absolute", False)), normalize=normalize,
                   clip=bool(config.get("clip", True)),
                   see_behind=bool(config.get("see_behind", False)), order=order)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.vehicles_count, len(self.features))


def default_features_range(lanes_count: int) -> dict[str, tuple[float, float]]:
    """highway-env's KinematicObservation ranges when the config gives none, on a
    straight road of ``lanes_count`` lanes (all of them side lanes of the ego's)."""
    from highway_env.road.lane import AbstractLane
    from highway_env.vehicle.kinematics import Vehicle

    v, w = float(Vehicle.MAX_SPEED), float(AbstractLane.DEFAULT_WIDTH)
    return {"x": (-5.0 * v, 5.0 * v), "y": (-w * lanes_count, w * lanes_count),
            "vx": (-2.0 * v, 2.0 * v), "vy": (-2.0 * v, 2.0 * v)}


@dataclass(frozen=True)
class DecodedRows:
    """One Kinematics observation in physical units.

    values: (n, len(features)) every row de-normalised; present: (n,) the row holds a
    vehicle; saturated: (n, len(features)) the value was clipped at its range's edge.
    """

    values: np.ndarray
    present: np.ndarray
    saturated: np.ndarray

    def column(self, layout: KinematicsLayout, name: str) -> np.ndarray:
        return self.values[:, layout.features.index(name)]


def decode_kinematics(observation: Any, layout: KinematicsLayout) -> DecodedRows:
    """Undo highway-env's normalisation: lmap([-1, 1] -> [min, max]) of every feature
    in features_range; mark clipped values and the padding rows."""
    raw = np.asarray(observation, dtype=float)
    if raw.shape != layout.shape:
        raise ValueError(f"Kinematics observation must have shape {layout.shape} "
                         f"(vehicles_count, features {list(layout.features)}), got {raw.shape}")
    if not np.isfinite(raw).all():
        raise ValueError("Kinematics observation contains NaN or infinite values")
    values = raw.copy()
    saturated = np.zeros(raw.shape, dtype=bool)
    for name, (low, high) in layout.features_range.items():
        if name not in layout.features:
            continue
        k = layout.features.index(name)
        values[:, k] = low + (raw[:, k] + 1.0) * 0.5 * (high - low)
        if layout.clip:
            saturated[:, k] = np.abs(raw[:, k]) >= 1.0 - SATURATION_TOLERANCE
    # Padding rows are zeros after normalisation; a real vehicle's row never is.
    present = np.any(raw != 0.0, axis=1)
    if "presence" in layout.features:
        present &= values[:, layout.features.index("presence")] > 0.5
    present[0] = True  # row 0 is the observer itself
    return DecodedRows(values, present, saturated)


@dataclass(frozen=True)
class RoadRows:
    """One observation in road coordinates (:mod:`predictors.road`).

    ego: (4,) s, d, s_dot, d_dot of the ego [m, m, m/s, m/s]; ego_heading_rad;
    ego_s_observed: False when the ego's x was clipped and ``s`` is dead-reckoned
    (``dead_reckoned_s_m``); others: (m, 4) the other present, unclipped rows in the
    TRACK_STATE layout.
    """

    ego: np.ndarray
    ego_heading_rad: float
    ego_s_observed: bool
    others: np.ndarray


def road_rows(observation: Any, layout: KinematicsLayout,
              dead_reckoned_s_m: float | None = None,
              lane_width_m: float = HIGHWAY_ENV_LANE_WIDTH_M) -> RoadRows:
    """A Kinematics observation -> the ego and the other vehicles in road coordinates.

    dead_reckoned_s_m: the ego's s to use when its x was clipped (default 0: the
    others are still placed exactly relative to the ego). A clipped ego y (the ego off
    the road, beyond the default +-4 m x lanes) is kept at the range's edge. Raises
    ValueError when the ego's x is clipped in an absolute observation (nothing can be
    placed then).
    """
    rows = decode_kinematics(observation, layout)
    cols = [layout.features.index(name) for name in POSITION_FEATURES]
    xyv = rows.values[:, cols]
    clipped = rows.saturated[:, cols]
    if layout.absolute and clipped[0, 0]:
        raise ValueError(
            f"the ego's x lies beyond features_range['x'] = {list(layout.features_range['x'])}"
            f" and was clipped: an absolute observation then places nobody; widen "
            f"features_range['x'] or set clip False")
    ego_xy = xyv[0].copy()
    ego_s_observed = not clipped[0, 0]
    lateral_offset = 0.5 * lane_width_m  # lane 0 is centred on y = 0
    ego = np.array([ego_xy[0] if ego_s_observed else (dead_reckoned_s_m or 0.0),
                    ego_xy[1] + lateral_offset, ego_xy[2], ego_xy[3]])
    usable = rows.present.copy()
    usable[0] = False
    usable &= ~clipped.any(axis=1)  # beyond the range: where it is, is unknown
    others = xyv[usable]
    if layout.absolute:
        others = others - ego_xy  # relative to the ego, as the relative layout gives them
    others = others + ego  # the relative (dx, dy, dvx, dvy) on the ego's road state
    heading = _ego_heading(rows, layout, ego_xy)
    return RoadRows(ego, heading, ego_s_observed, others)


def _ego_heading(rows: DecodedRows, layout: KinematicsLayout, ego_xy: np.ndarray) -> float:
    if "heading" in layout.features and not rows.saturated[0, layout.features.index("heading")]:
        return float(rows.column(layout, "heading")[0])
    if "cos_h" in layout.features and "sin_h" in layout.features:
        return float(math.atan2(rows.column(layout, "sin_h")[0],
                                rows.column(layout, "cos_h")[0]))
    # highway-env's velocity is speed x direction: its angle is the heading.
    return float(math.atan2(ego_xy[3], ego_xy[2])) if np.hypot(*ego_xy[2:]) > 0.1 else 0.0


# -- 10 Hz histories for the intent model --------------------------------------
def resample_history(track: Track, rate_hz: float = HISTORY_RATE_HZ,
                     max_rows: int = 30) -> Track:
    """``track`` with its history (and history covariance) linearly interpolated onto
    rows ``1 / rate_hz`` apart ending at its current row (at most ``max_rows``)."""
    history = track.history
    if history.shape[0] < 2:
        return track
    period = 1.0 / rate_hz
    t = history[:, 0]
    count = min(int(math.floor((t[-1] - t[0]) / period + 1e-6)) + 1, max_rows)
    times = t[-1] - period * np.arange(count - 1, -1, -1)
    rows = np.column_stack([times] + [np.interp(times, t, history[:, k])
                                      for k in range(1, history.shape[1])])
    covariance = track.history_covariance
    if covariance is not None:
        flat = covariance.reshape(covariance.shape[0], -1)
        covariance = np.column_stack([np.interp(times, t, flat[:, k])
                                      for k in range(flat.shape[1])]
                                     ).reshape(count, *covariance.shape[1:])
    return replace(track, history=rows, history_covariance=covariance)


class TenHzIntents:
    """An intent model wrapper that hands the model 10 Hz histories of the tracks and
    of the ego (the planner keeps the ego's rows at its own decision rate)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def __getattr__(self, name: str) -> Any:
        if name == "model":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.model, name)

    def reset(self) -> None:
        if hasattr(self.model, "reset"):
            self.model.reset()

    def predict(self, tracks: Sequence[Track], lanes: LaneLayout, ego: Track | None = None,
                targets: Collection[int] | None = None) -> dict[int, IntentDistribution]:
        tracks = [resample_history(t) for t in tracks]
        kwargs: dict[str, Any] = {}
        if ego is not None:
            kwargs["ego"] = resample_history(ego)
        if targets is not None:
            kwargs["targets"] = targets
        return dict(self.model.predict(tracks, lanes, **kwargs))


# -- actions -------------------------------------------------------------------
class MetaActions:
    """Decision -> DiscreteMetaAction index, from the ego's observed state alone.

    The env's MDPVehicle keeps a target lane and a speed set-point the observation
    does not show; this adapter replays them from the actions it sent (highway-env's
    rules: the set-point starts at the target speed nearest the initial speed;
    FASTER / SLOWER move it to the neighbour of the target speed nearest the current
    speed; a lane change moves the target lane by one, within the road).

    Each call: the set-point becomes the reachable one (IDLE, FASTER, SLOWER)
    nearest the plan's speed ``lookahead_s`` ahead (the decision period plus
    ``extra_s``: the set-point holds a whole period, and the env's speed controller
    lags by TAU_ACC = 0.6 s; ties go to the lower speed); a fallback plan is SLOWER.
    A target lane other than the set one is LANE_LEFT / LANE_RIGHT first, once the plan's
    lateral move is due (sims.drive.lane_change_due: a plan that first passes or drops
    back behind a car in the target lane keeps its lane until then; at 1 Hz that is the
    first decision at or after the planned start, up to a period late, never early),
    unless the speed must come down (SLOWER chosen), which then comes first.
    """

    def __init__(self, config: Mapping[str, Any], lanes_count: int, period_s: float,
                 extra_s: float = 1.0) -> None:
        from highway_env.envs.common.action import DiscreteMetaAction
        from highway_env.vehicle.controller import MDPVehicle

        self.longitudinal = bool(config.get("longitudinal", True))
        self.lateral = bool(config.get("lateral", True))
        if not (self.longitudinal or self.lateral):
            raise ValueError("DiscreteMetaAction with neither longitudinal nor lateral actions")
        actions = (DiscreteMetaAction.ACTIONS_ALL if self.longitudinal and self.lateral
                   else DiscreteMetaAction.ACTIONS_LONGI if self.longitudinal
                   else DiscreteMetaAction.ACTIONS_LAT)
        self.index = {label: int(k) for k, label in actions.items()}
        speeds = config.get("target_speeds")
        self.target_speeds_mps = np.asarray(
            speeds if speeds is not None else MDPVehicle.DEFAULT_TARGET_SPEEDS, dtype=float)
        if self.target_speeds_mps.ndim != 1 or self.target_speeds_mps.size < 1:
            raise ValueError(f"DiscreteMetaAction target_speeds must be a list of speeds, got "
                             f"{speeds!r}")
        self.lanes_count = lanes_count
        self.lookahead_s = period_s + extra_s
        self.reset()

    def reset(self) -> None:
        self.target_lane_id: int | None = None
        self.speed_index: int | None = None

    def speed_to_index(self, speed_mps: float) -> int:
        """MDPVehicle.speed_to_index: the nearest target speed of a uniform list."""
        speeds = self.target_speeds_mps
        if speeds.size == 1:
            return 0
        x = (speed_mps - speeds[0]) / (speeds[-1] - speeds[0])
        return int(np.clip(np.round(x * (speeds.size - 1)), 0, speeds.size - 1))

    def act(self, decision: Decision, ego: EgoState) -> int:
        if self.target_lane_id is None or self.speed_index is None:
            self.target_lane_id = ego.lane_id
            self.speed_index = self.speed_to_index(ego.speed_mps)
        now = self.speed_to_index(ego.speed_mps)
        options = {"IDLE": self.speed_index,
                   "FASTER": min(now + 1, self.target_speeds_mps.size - 1),
                   "SLOWER": max(now - 1, 0)}
        planned = planned_speed(decision, ego, self.lookahead_s)
        if decision.fallback:
            label = "SLOWER"
        else:
            label = min(options, key=lambda k: (
                abs(self.target_speeds_mps[options[k]] - planned),
                self.target_speeds_mps[options[k]], k != "IDLE"))
        slow_down = self.target_speeds_mps[options[label]] < \
            self.target_speeds_mps[self.speed_index]
        wanted = int(decision.target_lane_id)
        if self.lateral and wanted != self.target_lane_id and not (
                self.longitudinal and slow_down) and lane_change_due(decision, 0.0):
            step = -1 if wanted < self.target_lane_id else 1
            self.target_lane_id = int(np.clip(self.target_lane_id + step, 1, self.lanes_count))
            return self.index["LANE_LEFT" if step < 0 else "LANE_RIGHT"]
        if not self.longitudinal:
            return self.index["IDLE"]
        self.speed_index = options[label]
        return self.index[label]


def planned_speed(decision: Decision, ego: EgoState, t_s: float) -> float:
    """The decision's planned speed [m/s] ``t_s`` from now."""
    traj = decision.trajectory
    if traj.t_s.size >= 2:
        return float(np.interp(t_s, traj.t_s, traj.speed_mps))
    return ego.speed_mps + decision.acceleration_mps2 * t_s


class ContinuousActions:
    """Decision -> ContinuousAction through :class:`sims.drive.ContinuousDriver`, in the
    env's acceleration and steering ranges, only the axes the action config enables."""

    def __init__(self, config: Mapping[str, Any], period_s: float) -> None:
        from highway_env.envs.common.action import ContinuousAction

        if config.get("dynamical", False):
            raise ValueError("PlannerAgent drives the kinematic ContinuousAction; "
                             "config['action']['dynamical'] = True (BicycleVehicle) is not "
                             "supported")
        self.longitudinal = bool(config.get("longitudinal", True))
        self.lateral = bool(config.get("lateral", True))
        if not (self.longitudinal or self.lateral):
            raise ValueError("ContinuousAction with neither longitudinal nor lateral control")
        acceleration = tuple(config.get("acceleration_range")
                             or ContinuousAction.ACCELERATION_RANGE)
        steering = tuple(config.get("steering_range") or ContinuousAction.STEERING_RANGE)
        # The steering holds a whole period: aim the heading over at least that long, and
        # the lateral speed at the plan two periods ahead (the 10 Hz tuning overshoots
        # and leaves the road at 1 Hz).
        lateral = LateralControllerSettings(
            preview_s=max(LateralControllerSettings.preview_s, 2.0 * period_s),
            heading_time_constant_s=max(LateralControllerSettings.heading_time_constant_s,
                                        period_s),
            max_steering_rad=float(max(abs(steering[0]), abs(steering[1]))))
        self.driver = ContinuousDriver((float(acceleration[0]), float(acceleration[1])),
                                       (float(steering[0]), float(steering[1])),
                                       settings=lateral, dt_s=period_s)

    def reset(self) -> None:
        """No state."""

    def act(self, decision: Decision, ego: EgoState) -> np.ndarray:
        action = self.driver.act(decision, ego)
        if self.longitudinal and self.lateral:
            return action
        return action[:1] if self.longitudinal else action[1:]


# -- the agent -------------------------------------------------------------------
class PlannerAgent:
    """A lanechange planner driving a highway-env env from its observations.

    planner: a name of :data:`sims.baselines.PLANNERS` but the oracle (which needs
    the true intents): hybrid (default), mpc-cv, idm-mobil, idm-keep.
    planner_settings: settings of the MPC planners (default:
    configs/planner/default.yaml). tracker: the tracker's settings (default:
    DEFAULT_TRACKER with its miss and history counts scaled to the decision period).
    coast_s: how long a vehicle that left the observed set is still planned around.

    ``reset()`` after every ``env.reset()``; ``act(obs)`` every step. The last
    decision and tracks are kept in ``last_decision`` and ``last_tracks``.
    """

    def __init__(self, env: Any, planner: str = "hybrid",
                 planner_settings: PlannerSettings | None = None,
                 tracker: TrackerSettings | None = None,
                 coast_s: float = DEFAULT_COAST_S) -> None:
        from sims.baselines import ORACLE_PLANNERS, PLANNERS

        config = getattr(getattr(env, "unwrapped", env), "config", None)
        if not isinstance(config, Mapping):
            raise ValueError("PlannerAgent needs a highway-env environment (env.unwrapped."
                             f"config), got {type(env).__name__}")
        if "lanes_count" not in config:
            raise ValueError("PlannerAgent drives highway-env's straight multi-lane road: the "
                             "env's config has no 'lanes_count' (highway-v0, highway-fast-v0)")
        self.lanes = LaneLayout.uniform(int(config["lanes_count"]), HIGHWAY_ENV_LANE_WIDTH_M)
        self.layout = KinematicsLayout.from_config(config.get("observation") or {},
                                                   self.lanes.lane_count)
        frequency = float(config.get("policy_frequency", 1))
        if not frequency > 0:
            raise ValueError(f"policy_frequency must be positive, got {frequency}")
        self.period_s = 1.0 / frequency
        action_config = config.get("action") or {}
        kind = action_config.get("type")
        if kind == "DiscreteMetaAction":
            self.actions: MetaActions | ContinuousActions = MetaActions(
                action_config, self.lanes.lane_count, self.period_s)
        elif kind == "ContinuousAction":
            self.actions = ContinuousActions(action_config, self.period_s)
        else:
            raise ValueError(f"PlannerAgent drives {list(ACTION_TYPES)}; this env's action type "
                             f"is {kind!r} (config['action']['type'])")
        if planner not in PLANNERS or planner in ORACLE_PLANNERS:
            usable = sorted(set(PLANNERS) - ORACLE_PLANNERS)
            raise ValueError(f"PlannerAgent planner must be one of {usable}, got {planner!r}"
                             + (" (the oracle needs the true intents)"
                                if planner in ORACLE_PLANNERS else ""))
        self.planner_name = planner
        self.planner: Planner = self._make_planner(planner, planner_settings)
        if not coast_s >= 0:
            raise ValueError(f"coast_s must be >= 0, got {coast_s}")
        steps_per_s = frequency
        self.tracker_settings = tracker or replace(
            DEFAULT_TRACKER,
            delete_misses=max(1, round(coast_s * steps_per_s)),
            history_length=max(2, round(3.0 * steps_per_s) + 1),
            acceleration_window=max(2, round(2.0 * steps_per_s)),
        )
        self.tracker = Tracker(self.tracker_settings)
        self.reset()

    def _make_planner(self, name: str, settings: PlannerSettings | None) -> Planner:
        from sims.baselines import default_intent_model, make_planner

        if name != "hybrid" or math.isclose(self.period_s, 1.0 / HISTORY_RATE_HZ):
            return make_planner(name, settings)
        from planner.hybrid import HybridPlanner

        # sims.baselines' hybrid, with the model fed 10 Hz histories.
        settings = settings or PlannerSettings.from_yaml()
        model = default_intent_model(settings.intent.model_precision)
        return HybridPlanner(settings, intent_model=TenHzIntents(model),
                             use_observation_intents=False)

    def reset(self) -> None:
        """Forget the last episode: call after every ``env.reset()``."""
        self.planner.reset(self.lanes)
        model = getattr(self.planner, "intent_model", None)
        if model is not None and hasattr(model, "reset"):
            model.reset()  # the cached driving styles belong to the last episode
        self.tracker.reset()
        self.actions.reset()
        self._steps = 0
        self._last_ego: np.ndarray | None = None
        self.last_decision: Decision | None = None
        self.last_tracks: tuple[Track, ...] = ()
        self.last_rows: RoadRows | None = None

    @property
    def time_s(self) -> float:
        """The time of the next ``act`` since ``reset`` [s]."""
        return self._steps * self.period_s

    def observe(self, observation: Any) -> tuple[EgoState, tuple[Track, ...]]:
        """The ego and the tracked vehicles from one observation (advances the tracker)."""
        previous = self._last_ego
        rows = road_rows(observation, self.layout)
        if not rows.ego_s_observed and previous is not None:
            # The ego's x is clipped: integrate the observed speed from the last s.
            s = float(previous[0] + 0.5 * (previous[2] + rows.ego[2]) * self.period_s)
            rows = road_rows(observation, self.layout, dead_reckoned_s_m=s)
        t = self.time_s
        tracks = self.tracker.step(rows.others, t)
        tracks = tracks + self._provisional_tracks(rows.others, t)
        s, d, s_dot, d_dot = (float(x) for x in rows.ego)
        acceleration = 0.0 if previous is None else (s_dot - float(previous[2])) / self.period_s
        from highway_env.vehicle.kinematics import Vehicle

        ego = EgoState(s_m=s, d_m=d, speed_mps=s_dot, lane_id=int(self.lanes.lane_at(d)),
                       acceleration_mps2=acceleration, heading_rad=rows.ego_heading_rad,
                       lateral_speed_mps=d_dot, length_m=float(Vehicle.LENGTH),
                       width_m=float(Vehicle.WIDTH))
        self._last_ego = rows.ego
        self.last_rows = rows
        return ego, tracks

    def _provisional_tracks(self, others: np.ndarray, t_s: float) -> tuple[Track, ...]:
        """The rows no confirmed track took (a vehicle seen for the first time: the
        tracker confirms it only at its next scan, a whole decision period later at
        1 Hz) as one-row tracks, ids from PROVISIONAL_ID_BASE up."""
        taken = set(self.tracker.last_assignment.values())
        covariance = self.tracker_settings.measurement_covariance
        from highway_env.vehicle.kinematics import Vehicle

        return tuple(
            Track(PROVISIONAL_ID_BASE + k, others[k].copy(), covariance.copy(),
                  np.concatenate([[t_s], others[k]])[None, :], float(Vehicle.LENGTH),
                  float(Vehicle.WIDTH), history_covariance=covariance[None].copy())
            for k in range(others.shape[0]) if k not in taken)

    def act(self, observation: Any) -> Any:
        """One decision: the action (of the env's action type) for this observation."""
        ego, tracks = self.observe(observation)
        if not math.isclose(self.period_s, 1.0 / HISTORY_RATE_HZ):
            tracks = tuple(resample_history(t) for t in tracks)
        decision = self.planner.plan(Observation(ego=ego, tracks=tracks, lanes=self.lanes,
                                                 time_s=self.time_s))
        self._steps += 1
        self.last_decision, self.last_tracks = decision, tracks
        return self.actions.act(decision, ego)


__all__ = ["PlannerAgent", "KinematicsLayout", "road_rows", "decode_kinematics",
           "resample_history"]
