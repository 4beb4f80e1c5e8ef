"""highway-env built from a scenario, with the other drivers' mix applied.

:class:`HighwayWorld` is the closed-loop world: ``reset(seed)`` builds the
scenario's road (``env_id`` + ``env_config``), re-parameterises every other
vehicle with a driving style drawn from ``traffic.driver_mix`` (the recorder's
:data:`STYLE_PARAMETERS`, with the scenario's ``style_parameters`` on top), and
``step(action)`` advances one decision period. The ego's state is read in road coordinates
(:mod:`predictors.road`: ``s = x``, ``d = y + lane_width / 2``).

Start clearance: highway-env places its other vehicles one after another at
``spacing = 1 / vehicles_density`` of its default headway, so at density 3 a
vehicle can start 1-2 m ahead of the ego in its lane, a crash within 0.2 s that
no planner can avoid. ``reset`` removes other vehicles that start less than
:data:`MIN_START_GAP_M` (bumper to bumper) ahead of or behind the ego in its lane;
at density <= 2 highway-env never places one that close.

Native traffic (``traffic: {native: true}``): ``reset`` leaves the vehicles exactly as
highway-env created them, with their own IDM/MOBIL parameters and
``randomize_behavior``, no start clearance, the ego where the environment spawned it:
the settings of other people's published results (``configs/scenarios/peers/``). Only
the ego's desired speed is set (below), as highway-env's own DiscreteMetaAction ego
has one; the loop's decision and simulation rate (10 Hz) stay the loop's.

Driver styles ("randomised"): besides its style, every driver draws its own
IDM exponent, lane-change time constant and desired speed; IDM-style drivers
also draw their politeness and time headway, as in the data recorder.
"""

from __future__ import annotations

import bisect
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.messages import EgoState
from predictors.data.highway_recorder import (
    DRIVER_STYLES,
    STYLE_SPEED_FACTOR,
    RecorderSettings,
    stop_reversing,
)
from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout
from sims.cut_in import CutInSettings, make_cut_in_driver
from sims.scenarios import Scenario, env_class

ACTION_TYPES: tuple[str, ...] = ("continuous", "meta")
STRAIGHT_ROAD_ENVS: tuple[str, ...] = ("highway-v0", "highway-fast-v0")
"""Environments whose road is highway-env's straight_road_network (the fast road applies)."""
RENDER_CONFIG: dict[str, Any] = {"screen_width": 1000, "screen_height": 220, "scaling": 5.5}
"""Viewer size of rendered episodes (about 180 m of road around the ego)."""
MIN_START_GAP_M = 5.0  # [m] bumper gap in the ego's lane below which a start is a certain crash
DEFAULT_DURATION_S = 40.0  # [s] episode cap where the environment's config has no "duration"


@dataclass(frozen=True)
class SimSettings:
    """How the closed loop drives highway-env (SI units)."""

    decision_hz: int = 10
    """Loop steps per second (highway-env ``policy_frequency``): an action every step."""
    planner_hz: int = 10
    """Planner calls per second, a divisor of ``decision_hz``. Between two calls the
    driver follows the last plan at its own time offset (its acceleration profile and
    lateral path, :mod:`sims.drive`); perception still runs every loop step."""
    substeps: int = 1
    """Simulation steps per decision (``simulation_frequency = decision_hz * substeps``)."""
    action: str = "continuous"
    """"continuous" (ContinuousAction: acceleration + steering) or "meta" (DiscreteMetaAction)."""
    acceleration_range_mps2: tuple[float, float] = (-8.0, 6.0)
    """ContinuousAction's acceleration range; -8 m/s^2 is a full emergency stop on dry road."""
    fast_road: bool = True
    """On straight roads, use the recorder's numpy neighbour search and collision
    check (same results, about 5x faster with 50 vehicles)."""
    ego_target_speed_mps: float = 30.0
    """The speed the other drivers' MOBIL assumes the ego wants when it judges a lane
    change in front of it (see :meth:`HighwayWorld.reset`)."""

    def __post_init__(self) -> None:
        if self.decision_hz < 1 or self.substeps < 1:
            raise ValueError("decision_hz and substeps must be positive integers")
        if (isinstance(self.planner_hz, bool) or not isinstance(self.planner_hz, int)
                or self.planner_hz < 1 or self.decision_hz % self.planner_hz):
            divisors = [k for k in range(self.decision_hz, 0, -1) if self.decision_hz % k == 0]
            raise ValueError(f"planner_hz must be a whole divisor of the loop's "
                             f"{self.decision_hz} Hz (one of {divisors}), got "
                             f"{self.planner_hz!r}")
        if not self.ego_target_speed_mps > 0:
            raise ValueError(f"ego_target_speed_mps must be positive, got "
                             f"{self.ego_target_speed_mps}")
        if self.action not in ACTION_TYPES:
            raise ValueError(f"action must be one of {ACTION_TYPES}, got {self.action!r}")
        low, high = self.acceleration_range_mps2
        if not low < 0 < high:
            raise ValueError(f"acceleration_range_mps2 must straddle 0, got "
                             f"{self.acceleration_range_mps2}")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.decision_hz

    @property
    def steps_per_plan(self) -> int:
        """Loop steps from one planner call to the next."""
        return self.decision_hz // self.planner_hz


def env_config(scenario: Scenario, settings: SimSettings) -> dict[str, Any]:
    """highway-env config: the loop's action and frequencies, then the scenario's overrides."""
    if settings.action == "continuous":
        action: dict[str, Any] = {
            "type": "ContinuousAction",
            "acceleration_range": list(settings.acceleration_range_mps2),
            "speed_range": [0.0, 40.0],  # no reversing under hard braking
        }
    else:
        action = {"type": "DiscreteMetaAction", "target_speeds": [0, 5, 10, 15, 20, 25, 30]}
    config: dict[str, Any] = {
        "action": action,
        "policy_frequency": settings.decision_hz,
        "simulation_frequency": settings.decision_hz * settings.substeps,
        # the loop reads the road directly; the cheapest observation is never computed
        "observation": {"type": "Kinematics", "vehicles_count": 1},
    }
    config.update(scenario.env_config)
    if config["simulation_frequency"] % config["policy_frequency"]:
        raise ValueError(
            f"scenario {scenario.name!r}: simulation_frequency "
            f"{config['simulation_frequency']} must be a multiple of policy_frequency "
            f"{config['policy_frequency']}")
    return config


class HighwayWorld:
    """One highway-env environment of a scenario, reset per seeded episode."""

    def __init__(self, scenario: Scenario, settings: SimSettings | None = None,
                 render: bool = False) -> None:
        if render and os.environ.get("SDL_VIDEODRIVER", "dummy") == "dummy":
            # highway-env's viewer draws nothing under SDL's "dummy" driver; "offscreen"
            # renders headless too.
            os.environ["SDL_VIDEODRIVER"] = "offscreen"
        self.scenario = scenario
        self.settings = settings or SimSettings()
        self.native_traffic = scenario.native_traffic
        self.traffic: RecorderSettings | None = (
            None if self.native_traffic else scenario.recorder_settings())
        self.cut_in: CutInSettings | None = scenario.cut_in_settings()
        self.cut_in_drivers = 0
        """Other vehicles the last reset made cut-in drivers (:mod:`sims.cut_in`)."""
        self.config = env_config(scenario, self.settings)
        if render:
            for key, value in RENDER_CONFIG.items():
                self.config.setdefault(key, value)
        self.env: Any = _closed_loop_class(env_class(scenario.env_id))(
            config=self.config, render_mode="rgb_array" if render else None)
        self.base: Any = self.env
        self.lane_width_m = HIGHWAY_ENV_LANE_WIDTH_M
        self.lanes = LaneLayout.uniform(self._main_lane_count(), self.lane_width_m)
        self.duration_s = float(self.base.config.get("duration", DEFAULT_DURATION_S))
        self.styles: dict[int, str] = {}
        """Index in road.vehicles -> driving style of that vehicle."""
        self.time_s = 0.0
        self.removed_at_start = 0
        """Other vehicles the last reset removed for starting inside the ego (see above)."""

    def _main_lane_count(self) -> int:
        """The lanes the planner models: the config's ``lanes_count`` where the
        environment has one, else (merge-v0) the lanes of the road section the ego
        starts on, which a reset builds."""
        lanes_count = self.base.config.get("lanes_count")
        if lanes_count is not None:
            return int(lanes_count)
        self.env.reset(seed=0)
        start, end, _ = self.base.vehicle.lane_index
        return len(self.base.road.network.graph[start][end])

    # -- episode -------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """A new episode; the same seed gives the same road, traffic and styles."""
        self.env.reset(seed=int(seed))
        if self.settings.fast_road and self.scenario.env_id in STRAIGHT_ROAD_ENVS:
            from predictors.data.highway_recorder import fast_straight_road_class

            self.base.road.__class__ = fast_straight_road_class()
        self.time_s = 0.0
        self.removed_at_start = 0
        self.styles = {}
        if not self.native_traffic:
            self._clear_start()
            self._apply_driver_mix(np.random.default_rng([int(seed), 1]))
        if self.cut_in is not None:
            self._add_cut_in_drivers(np.random.default_rng([int(seed), 3]), self.cut_in)
        ego = self.ego_vehicle
        if getattr(ego, "target_speed", None) is None:
            # ContinuousAction's ego is a bare Vehicle without a target speed: MOBIL then
            # predicts (IDM with a desired speed of ~0) that it would brake without limit
            # behind anyone cutting in, so no other driver ever changed lanes in front of
            # it. Give it the desired speed of an ordinary driver.
            ego.target_speed = self.settings.ego_target_speed_mps

    def _clear_start(self) -> None:
        ego = self.ego_vehicle
        road = self.base.road
        kept = []
        for vehicle in road.vehicles:
            if vehicle is not ego:
                same_lane = abs(vehicle.position[1] - ego.position[1]) < 0.5 * self.lane_width_m
                gap = abs(vehicle.position[0] - ego.position[0]) - 0.5 * (vehicle.LENGTH
                                                                           + ego.LENGTH)
                if same_lane and gap < MIN_START_GAP_M:
                    continue
            kept.append(vehicle)
        self.removed_at_start = len(road.vehicles) - len(kept)
        road.vehicles = kept

    def _apply_driver_mix(self, rng: np.random.Generator) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        traffic = self.traffic
        assert traffic is not None  # only non-native traffic has a driver mix
        shares = np.array([traffic.driver_mix.get(s, 0.0) for s in DRIVER_STYLES], dtype=float)
        shares = shares / shares.sum()
        self.styles = {}
        for index, vehicle in enumerate(self.base.road.vehicles):
            if vehicle is self.ego_vehicle or not isinstance(vehicle, IDMVehicle):
                continue
            style = DRIVER_STYLES[int(rng.choice(len(DRIVER_STYLES), p=shares))]
            self.styles[index] = style
            # Per-vehicle parameters are instance attributes shadowing the class ones.
            for name, value in traffic.parameters_of(style).items():
                setattr(vehicle, name, value)
            vehicle.DELTA = rng.uniform(3.5, 4.5)
            if style == "idm":
                vehicle.POLITENESS = rng.uniform(0.0, 0.4)
                vehicle.TIME_WANTED = rng.uniform(1.2, 1.8)
            tau = rng.uniform(*traffic.lane_change_time_range_s)
            vehicle.TAU_LATERAL = tau
            vehicle.KP_LATERAL = 1.0 / tau
            desired = rng.uniform(*traffic.desired_speed_range_mps) * STYLE_SPEED_FACTOR[style]
            if getattr(vehicle, "target_speed", None) is not None:
                vehicle.target_speed = float(desired)

    def _add_cut_in_drivers(self, rng: np.random.Generator, settings: CutInSettings) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        ego = self.ego_vehicle
        self.cut_in_drivers = 0
        for vehicle in self.base.road.vehicles:
            if vehicle is not ego and isinstance(vehicle, IDMVehicle) \
                    and rng.random() < settings.share:
                make_cut_in_driver(vehicle, ego, settings)
                self.cut_in_drivers += 1

    def step(self, action: Any) -> tuple[bool, bool]:
        """Advance one decision period with ``action``; returns (crashed, done).

        Steps the unwrapped environment's simulation directly: highway-env's
        ``step`` would also compute an observation and a reward (a third of
        its time with 50 vehicles) that the closed loop never reads.
        """
        base = self.base
        base.time += 1.0 / base.config["policy_frequency"]
        base._simulate(action)
        # as in the recorder: stopped IDM drivers stand still instead of creeping backwards
        # (once a decision period: after every simulation step at the default substeps 1)
        stop_reversing(v for v in base.road.vehicles if v is not self.ego_vehicle)
        self.time_s = float(base.time)
        crashed = bool(self.ego_vehicle.crashed)
        done = crashed or bool(base._is_terminated()) or self.time_s >= self.duration_s - 1e-9
        return crashed, done

    def render(self) -> np.ndarray:
        frame = self.env.render()
        if frame is None:
            raise RuntimeError("HighwayWorld was built without render=True")
        return np.asarray(frame)

    def close(self) -> None:
        self.env.close()

    # -- state ---------------------------------------------------------------
    @property
    def road(self) -> Any:
        return self.base.road

    @property
    def ego_vehicle(self) -> Any:
        return self.base.vehicle

    def ego_state(self) -> EgoState:
        v = self.ego_vehicle
        x, y = v.position.tolist()
        d = y + 0.5 * self.lane_width_m
        velocity = v.velocity  # a property that builds arrays: read once
        # = self.lanes.lane_at(d) (searchsorted, clipped), without arrays for one number
        lane = min(max(bisect.bisect_right(self.lanes.boundaries_m, d), 1),
                   self.lanes.lane_count)
        return EgoState(
            s_m=x, d_m=d,
            speed_mps=float(velocity[0]),
            lane_id=lane,
            acceleration_mps2=float(v.action.get("acceleration", 0.0)),
            heading_rad=float(v.heading),
            lateral_speed_mps=float(velocity[1]),
            length_m=float(v.LENGTH), width_m=float(v.WIDTH),
        )


def _closed_loop_class(base: type) -> type:
    """``base`` with rewards that accept any action: highway-env's merge rewards test
    the action against discrete indices and fail on a ContinuousAction array during
    ``reset``; the closed loop never reads rewards."""

    class ClosedLoopEnv(base):
        def _rewards(self, action: Any) -> Any:
            if isinstance(action, np.ndarray) and action.size > 1:
                action = None
            return super()._rewards(action)

    ClosedLoopEnv.__name__ = ClosedLoopEnv.__qualname__ = base.__name__
    return ClosedLoopEnv
