"""Baselines behind the Planner interface, and the planner registry of the CLI.

IDM/MOBIL: highway-env's own :class:`IDMVehicle` decides for the ego. Each
step rebuilds a shadow highway-env road from the *observation* (the ego and
its tracks, so the baseline sees exactly what the hybrid planner sees, noise
included), puts an IDMVehicle carrying the ego's state, target lane and MOBIL
timer on it, and reads the acceleration and target lane its ``act()`` picks.
The other vehicles are IDMVehicles whose desired speed is their current speed
(what MOBIL assumes of the followers it may cut in front of).

Planner names (``--planner``): see :data:`PLANNERS`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.base import Planner
from planner.messages import Decision, Observation, PlannedTrajectory
from planner.settings import PlannerSettings
from predictors.road import LaneLayout

IDM_DESIRED_SPEED_MPS = 30.0  # [m/s] highway-env's speed limit and the hybrid planner's cruise
SHADOW_ROAD_LENGTH_M = 1.0e6  # [m] the shadow lanes outlast any episode
PLAN_TIMES_S = np.linspace(0.0, 5.0, 26)  # [s] the constant-acceleration plan of the baselines


class IdmMobilPlanner(Planner):
    """The ego drives like highway-env's traffic: IDM longitudinally, MOBIL lane changes.

    enable_lane_change: False gives lane-keeping IDM.
    """

    name = "idm-mobil"

    def __init__(self, enable_lane_change: bool = True,
                 desired_speed_mps: float = IDM_DESIRED_SPEED_MPS) -> None:
        super().__init__()
        self.enable_lane_change = enable_lane_change
        self.desired_speed_mps = desired_speed_mps
        if not enable_lane_change:
            self.name = "idm-keep"
        self._road: Any = None
        self._target_lane: int | None = None
        self._timer = 0.0
        self._last_time: float | None = None

    def _reset(self, lanes: LaneLayout) -> None:
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import Road, RoadNetwork

        network = RoadNetwork()
        for lane_id in lanes.lane_ids:
            y = float(lanes.lane_center_m(lane_id))
            network.add_lane("0", "1", StraightLane(
                [-SHADOW_ROAD_LENGTH_M, y], [SHADOW_ROAD_LENGTH_M, y],
                width=float(lanes.lane_width_m(lane_id)),
                line_types=(LineType.STRIPED, LineType.STRIPED),
                speed_limit=self.desired_speed_mps,
            ))
        # np_random is only used by randomize_behavior, which the shadow never calls.
        self._road = Road(network=network, np_random=np.random.RandomState(0),
                          record_history=False)
        self._target_lane = None
        self._timer = 0.0
        self._last_time = None

    def _plan(self, observation: Observation) -> Decision:
        from highway_env.vehicle.behavior import IDMVehicle

        ego, lanes = observation.ego, observation.lanes
        if self._last_time is not None:
            self._timer += max(observation.time_s - self._last_time, 0.0)
        self._last_time = observation.time_s
        road = self._road
        road.vehicles = []
        for track in observation.tracks:
            s, d, s_dot, d_dot = (float(x) for x in track.mean)
            other = IDMVehicle(road, np.array([s, d]), heading=math.atan2(d_dot, s_dot),
                               speed=math.hypot(s_dot, d_dot), target_speed=max(s_dot, 0.1),
                               enable_lane_change=False, timer=0.0)
            other.LENGTH, other.WIDTH = track.length_m, track.width_m
            road.vehicles.append(other)
        if self._target_lane is None:
            self._target_lane = ego.lane_id
        vehicle = IDMVehicle(road, np.array([ego.s_m, ego.d_m]), heading=ego.heading_rad,
                             speed=ego.speed_mps, target_lane_index=("0", "1",
                                                                     self._target_lane - 1),
                             target_speed=self.desired_speed_mps,
                             enable_lane_change=self.enable_lane_change,
                             timer=self._timer if self._timer > 0 else 1e-9)
        vehicle.LENGTH, vehicle.WIDTH = ego.length_m, ego.width_m
        road.vehicles.append(vehicle)
        vehicle.act()
        self._timer = float(vehicle.timer)
        target_lane = int(vehicle.target_lane_index[2]) + 1
        self._target_lane = target_lane
        acceleration = float(vehicle.action["acceleration"])
        centre = float(lanes.lane_center_m(target_lane))
        action = "keep" if target_lane == ego.lane_id else (
            "left" if target_lane < ego.lane_id else "right")
        return Decision(
            action=action, target_lane_id=target_lane,
            trajectory=constant_acceleration_plan(ego.s_m, ego.speed_mps, acceleration, centre),
            acceleration_mps2=acceleration, target_d_m=centre,
        )


def constant_acceleration_plan(s_m: float, speed_mps: float, acceleration_mps2: float,
                               d_m: float, t_s: np.ndarray = PLAN_TIMES_S) -> PlannedTrajectory:
    """The plan a rule-based baseline implies: hold the acceleration (stopping at
    standstill) on the target lane's centre line."""
    t_stop = math.inf if acceleration_mps2 >= 0 else speed_mps / -acceleration_mps2
    t = np.minimum(t_s, t_stop)
    speed = np.maximum(speed_mps + acceleration_mps2 * t, 0.0)
    s = s_m + speed_mps * t + 0.5 * acceleration_mps2 * t**2
    acc = np.where(t_s < t_stop, acceleration_mps2, 0.0)
    return PlannedTrajectory(t_s.copy(), s, np.full(t_s.size, d_m), speed, acc)


# -- registry -----------------------------------------------------------------
def _hybrid(settings: PlannerSettings | None = None) -> Planner:
    from planner.hybrid import HybridPlanner

    settings = settings or PlannerSettings.from_yaml()
    model = default_intent_model(settings.intent.model_precision)
    # The model is shared within the process (loading it takes seconds); what it caches
    # per track (the driving styles) must not leak from one episode into the next.
    if hasattr(model, "reset"):
        model.reset()
    return HybridPlanner(settings, intent_model=model, use_observation_intents=False)


def _mpc_cv(settings: PlannerSettings | None = None) -> Planner:
    from planner.baselines import constant_velocity_mpc

    return constant_velocity_mpc(settings or PlannerSettings.from_yaml())


def _mpc_oracle(settings: PlannerSettings | None = None) -> Planner:
    from planner.baselines import oracle_intent_mpc

    return oracle_intent_mpc(settings or PlannerSettings.from_yaml())


def _idm(enable_lane_change: bool) -> Callable[[PlannerSettings | None], Planner]:
    def make(settings: PlannerSettings | None = None) -> Planner:
        # IDM/MOBIL drives by highway-env's own parameters: planner settings do not apply
        return IdmMobilPlanner(enable_lane_change=enable_lane_change)

    return make


@functools.cache
def default_intent_model(precision: str = "float32") -> Any:
    """The shipped learned intent model at ``precision`` (IntentSettings.model_precision).
    At float32 a missing weight file gives KeepLaneIntentModel (everyone keeps their lane)
    instead; at int8, the planner's default, it is an error.
    Loaded once per process and precision, and reset for every new hybrid planner (one
    episode at a time per process)."""
    import predictors.intent as intent

    try:
        return intent.load_default_intent_model(precision)  # refuses an unknown precision
    except (OSError, RuntimeError, ValueError, ImportError):
        if precision != "float32":
            raise  # int8 asked for (or an unknown precision): never keep-lane intents instead
        return intent.KeepLaneIntentModel()  # no shipped weights: keep-lane intents


@dataclass(frozen=True)
class PlannerEntry:
    """One ``--planner`` choice: how to build it and what the loop owes it."""

    make: Callable[[PlannerSettings | None], Planner]
    uses_settings: bool
    """Built on planner.HybridPlanner: planner settings (--planner-config) apply."""
    oracle: bool = False
    """Its observations carry the true intents and driving styles."""


PLANNERS: dict[str, PlannerEntry] = {
    "hybrid": PlannerEntry(_hybrid, uses_settings=True),
    "idm-mobil": PlannerEntry(_idm(True), uses_settings=False),
    "mpc-cv": PlannerEntry(_mpc_cv, uses_settings=True),
    "mpc-oracle": PlannerEntry(_mpc_oracle, uses_settings=True, oracle=True),
    "idm-keep": PlannerEntry(_idm(False), uses_settings=False),
}
"""hybrid: the chance-constrained interaction-aware MPC with the learned intents;
idm-mobil: highway-env's IDM + MOBIL; mpc-cv: the same MPC with every vehicle
predicted to keep its lane at constant speed, no intents, no interaction model
(planner.baselines); mpc-oracle: the MPC
with the true intents and driving styles; idm-keep: IDM, never changing lanes."""

SETTINGS_PLANNERS: frozenset[str] = frozenset(
    name for name, entry in PLANNERS.items() if entry.uses_settings)
"""Planners built on planner.HybridPlanner: planner settings (--planner-config) apply."""

ORACLE_PLANNERS: frozenset[str] = frozenset(
    name for name, entry in PLANNERS.items() if entry.oracle)
"""Planners whose observations carry the true intents."""


def make_planner(name: str, settings: PlannerSettings | None = None) -> Planner:
    """A fresh planner; ``settings`` (default: configs/planner/default.yaml) for the
    planners built on planner.HybridPlanner (hybrid, mpc-cv, mpc-oracle), ignored by
    the IDM ones."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; available: {sorted(PLANNERS)}")
    return PLANNERS[name].make(settings)
