"""Record highway-env traffic as NGSIM-style trajectories.

A straight multi-lane section like NGSIM's: vehicles enter a lead-in zone
upstream of it with random headways, drive with highway-env's IDM
(longitudinal) and MOBIL (lane changes) under randomised parameters and a mix
of driving styles, and leave past its downstream end. Every vehicle on the
recorded stretch is sampled at 10 Hz, its position measured from the start of
the recorded stretch (as NGSIM measures from the start of its study area).

The lead-in matters: a vehicle that has just entered has an empty road behind
it in every lane, so MOBIL finds lane changes cheap there; recorded from the
entry on, the lane changes cluster near s = 0 with empty rear gaps and a
model learns "no one behind => lane change". Past the lead-in, traffic behind
every vehicle has formed as it would on a real road.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from predictors.data.schema import FRAME_DT_S, Trajectories, make_trajectories
from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout
from predictors.settings import settings_from_dict

DRIVER_STYLES: tuple[str, ...] = ("idm", "aggressive", "defensive")

# Per-style overrides of highway-env's IDMVehicle parameters. Aggressive
# drivers follow closer, accelerate harder, change lanes for small gains and
# ignore the followers they cut in front of; defensive ones the opposite.
STYLE_PARAMETERS: dict[str, dict[str, float]] = {
    "idm": {},
    "aggressive": {
        "TIME_WANTED": 0.9,  # [s]
        "DISTANCE_WANTED": 7.0,  # [m] jam distance incl. vehicle length
        "COMFORT_ACC_MAX": 4.0,  # [m/s2]
        "POLITENESS": 0.0,
        "LANE_CHANGE_MIN_ACC_GAIN": 0.05,  # [m/s2]
        "LANE_CHANGE_MAX_BRAKING_IMPOSED": 4.0,  # [m/s2]
        "LANE_CHANGE_DELAY": 0.5,  # [s]
    },
    "defensive": {
        "TIME_WANTED": 2.2,
        "DISTANCE_WANTED": 12.0,
        "COMFORT_ACC_MAX": 2.0,
        "POLITENESS": 0.6,
        "LANE_CHANGE_MIN_ACC_GAIN": 0.4,
        "LANE_CHANGE_MAX_BRAKING_IMPOSED": 1.0,
        "LANE_CHANGE_DELAY": 2.0,
    },
}
STYLE_PARAMETER_NAMES: tuple[str, ...] = (
    "TIME_WANTED", "DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "POLITENESS",
    "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED", "LANE_CHANGE_DELAY",
)
"""IDMVehicle parameters a scenario's ``traffic.style_parameters`` may set per style."""
STYLE_SPEED_FACTOR = {"idm": 1.0, "aggressive": 1.12, "defensive": 0.9}
"""Desired speed of a style relative to the drawn desired speed."""

CAR_CLASS, TRUCK_CLASS = 2, 3  # NGSIM v_Class codes


@dataclass(frozen=True)
class RecorderSettings:
    lanes_count: int = 4
    lane_width_m: float = HIGHWAY_ENV_LANE_WIDTH_M
    road_length_m: float = 600.0
    """Recorded stretch [m] (NGSIM's US-101 section is 640 m)."""
    lead_in_m: float = 200.0
    """Road simulated upstream of the recorded stretch, where vehicles enter [m]:
    long enough (~7 s at highway speed, beyond the 100 m gap cap of the
    features) for the traffic behind an entering vehicle to fill in and for the
    burst of lane changes into the empty lanes at the entry to be over."""
    exit_tail_m: float = 200.0
    """Road simulated beyond the recorded stretch so that vehicles near its end
    still see traffic ahead [m]."""
    density_veh_per_km_per_lane: float = 20.0
    """Initial density and, times the mean speed, the inflow."""
    desired_speed_range_mps: tuple[float, float] = (22.0, 32.0)
    truck_fraction: float = 0.05
    driver_mix: dict[str, float] = field(
        default_factory=lambda: {"idm": 0.6, "aggressive": 0.2, "defensive": 0.2}
    )
    """Share of each driving style; normalised to sum to one."""
    lane_change_time_range_s: tuple[float, float] = (0.4, 1.0)
    """Range of the lateral controller's time constant: how briskly drivers change lanes."""
    style_parameters: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per style, IDMVehicle parameters that replace :data:`STYLE_PARAMETERS`' (e.g.
    ``{aggressive: {LANE_CHANGE_MAX_BRAKING_IMPOSED: 9.0}}`` for drivers who cut in
    whatever braking they force on the follower)."""
    position_noise_m: float = 0.0
    """Std of Gaussian noise added to recorded positions, to mimic sensed data [m]."""
    substeps: int = 2
    """Simulation steps per recorded 10 Hz frame."""

    def __post_init__(self) -> None:
        if self.lanes_count < 1:
            raise ValueError(f"lanes_count must be at least 1, got {self.lanes_count}")
        for name in ("lane_width_m", "road_length_m", "density_veh_per_km_per_lane"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("lead_in_m", "exit_tail_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        unknown = sorted(set(self.driver_mix) - set(DRIVER_STYLES))
        if unknown:
            raise ValueError(f"unknown driver style(s) {unknown} in driver_mix; known: "
                             f"{list(DRIVER_STYLES)}")
        shares = np.array(list(self.driver_mix.values()), dtype=float)
        if shares.size == 0 or np.any(shares < 0) or shares.sum() <= 0:
            raise ValueError(f"driver_mix needs non-negative shares with a positive sum, got "
                             f"{self.driver_mix}")
        for style, parameters in self.style_parameters.items():
            if style not in DRIVER_STYLES:
                raise ValueError(f"unknown driver style {style!r} in style_parameters; known: "
                                 f"{list(DRIVER_STYLES)}")
            if not isinstance(parameters, dict):
                raise ValueError(f"style_parameters.{style} must be a mapping of IDMVehicle "
                                 f"parameters, got {parameters!r}")
            bad = sorted(set(parameters) - set(STYLE_PARAMETER_NAMES))
            if bad:
                raise ValueError(f"unknown parameter(s) {bad} in style_parameters.{style}; "
                                 f"known: {list(STYLE_PARAMETER_NAMES)}")
            for name, value in parameters.items():
                if isinstance(value, bool) or not isinstance(value, int | float) \
                        or not np.isfinite(value):
                    raise ValueError(f"style_parameters.{style}.{name} must be a finite "
                                     f"number, got {value!r}")
        low, high = self.desired_speed_range_mps
        if not 0 < low <= high:
            raise ValueError(f"desired_speed_range_mps must be 0 < low <= high, got "
                             f"{self.desired_speed_range_mps}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {self.substeps}")

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> RecorderSettings:
        return settings_from_dict(cls, values, "traffic")

    def parameters_of(self, style: str) -> dict[str, float]:
        """The IDMVehicle parameters of a driving style: :data:`STYLE_PARAMETERS`
        with this traffic's ``style_parameters`` on top."""
        return {**STYLE_PARAMETERS[style], **self.style_parameters.get(style, {})}

    @property
    def lanes(self) -> LaneLayout:
        return LaneLayout.uniform(self.lanes_count, self.lane_width_m)

    @property
    def simulated_length_m(self) -> float:
        """Lead-in + recorded stretch + exit tail [m]."""
        return self.lead_in_m + self.road_length_m + self.exit_tail_m


@functools.cache
def fast_straight_road_class() -> type:
    """A highway-env Road specialised to parallel straight lanes: neighbour
    look-ups and collision checks use numpy over the vehicles' positions
    instead of highway-env's all-pairs Python loops (about 10x faster on a
    busy section), with the same results on such roads. Built on first use so
    that importing this module does not import highway-env; the closed loop
    (sims/env.py) uses it too."""
    from highway_env.road.road import Road

    class FastStraightRoad(Road):
        def act(self) -> None:
            self._x = np.array([v.position[0] for v in self.vehicles])
            self._y = np.array([v.position[1] for v in self.vehicles])
            super().act()

        def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
            lane_index = lane_index or vehicle.lane_index
            if not lane_index:
                return None, None
            lane = self.network.get_lane(lane_index)
            s = vehicle.position[0] - lane.start[0]
            # highway-env's on_lane with margin=1: within half a lane width plus 1 m.
            on_lane = np.abs(self._y - lane.start[1]) <= 0.5 * lane.width_at(s) + 1.0
            ahead = on_lane & (self._x >= vehicle.position[0])
            behind = on_lane & (self._x < vehicle.position[0])
            front = rear = None
            candidates = np.flatnonzero(ahead)
            candidates = candidates[[self.vehicles[i] is not vehicle for i in candidates]]
            if candidates.size:
                front = self.vehicles[int(candidates[np.argmin(self._x[candidates])])]
            candidates = np.flatnonzero(behind)
            if candidates.size:
                rear = self.vehicles[int(candidates[np.argmax(self._x[candidates])])]
            return front, rear

        def step(self, dt: float) -> None:
            for vehicle in self.vehicles:
                vehicle.step(dt)
            x = np.array([v.position[0] for v in self.vehicles])
            order = np.argsort(x)
            reach = 30.0  # [m] beyond any two vehicles' half-lengths plus a step's travel
            for rank, i in enumerate(order):
                for j in order[rank + 1:]:
                    if x[j] - x[i] > reach:
                        break
                    self.vehicles[i].handle_collisions(self.vehicles[j], dt)

    return FastStraightRoad


class _Section:
    """The simulated road and the vehicles on it (highway-env objects)."""

    def __init__(self, settings: RecorderSettings, rng: np.random.Generator) -> None:
        from highway_env.road.lane import LineType, StraightLane
        from highway_env.road.road import RoadNetwork

        self.settings = settings
        self.rng = rng
        network = RoadNetwork()
        length = settings.simulated_length_m
        for lane in range(settings.lanes_count):
            y = lane * settings.lane_width_m
            lines = (
                LineType.CONTINUOUS_LINE if lane == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if lane == settings.lanes_count - 1 else LineType.NONE,
            )
            network.add_lane("0", "1", StraightLane(
                [0.0, y], [length, y], width=settings.lane_width_m, line_types=lines,
                speed_limit=settings.desired_speed_range_mps[1] * 1.2,
            ))
        # highway-env draws its own randomness (MOBIL timers, behaviour) from np_random.
        road_class = fast_straight_road_class()
        self.road = road_class(network=network, record_history=False,
                               np_random=np.random.RandomState(rng.integers(2**31)))
        self.next_id = 1
        self.crashed = 0
        self.styles: dict[int, str] = {}
        self.classes: dict[int, int] = {}
        shares = np.array([settings.driver_mix.get(s, 0.0) for s in DRIVER_STYLES], dtype=float)
        self.style_shares = shares / shares.sum()
        mean_speed = float(np.mean(settings.desired_speed_range_mps))
        self.inflow_veh_per_s = settings.density_veh_per_km_per_lane / 1000.0 * mean_speed
        self.next_entry_s = rng.exponential(1.0 / self.inflow_veh_per_s, settings.lanes_count)

    def populate(self) -> None:
        """Fill the section at the set density, so recording can start at once."""
        spacing = 1000.0 / self.settings.density_veh_per_km_per_lane
        length = self.settings.simulated_length_m
        for lane in range(self.settings.lanes_count):
            s = self.rng.uniform(0.0, spacing)
            while s < length:
                self.spawn(lane, s, speed=None)
                s += spacing * self.rng.uniform(0.6, 1.4)

    def spawn(self, lane: int, s: float, speed: float | None) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        settings = self.settings
        style = DRIVER_STYLES[int(self.rng.choice(len(DRIVER_STYLES), p=self.style_shares))]
        truck = self.rng.random() < settings.truck_fraction
        desired = self.rng.uniform(*settings.desired_speed_range_mps) * STYLE_SPEED_FACTOR[style]
        if truck:
            desired = min(desired, settings.desired_speed_range_mps[0])
        lane_object = self.road.network.get_lane(("0", "1", lane))
        vehicle = IDMVehicle(
            self.road, lane_object.position(s, 0.0), heading=lane_object.heading_at(s),
            speed=desired if speed is None else min(speed, desired), target_speed=desired,
        )
        # Per-vehicle parameters are instance attributes shadowing IDMVehicle's class ones.
        for name, value in settings.parameters_of(style).items():
            setattr(vehicle, name, value)
        vehicle.DELTA = self.rng.uniform(3.5, 4.5)
        if style == "idm":
            vehicle.POLITENESS = self.rng.uniform(0.0, 0.4)
            vehicle.TIME_WANTED = self.rng.uniform(1.2, 1.8)
        tau = self.rng.uniform(*settings.lane_change_time_range_s)
        vehicle.TAU_LATERAL = tau
        vehicle.KP_LATERAL = 1.0 / tau
        if truck:
            vehicle.LENGTH, vehicle.WIDTH = self.rng.uniform(10.0, 14.0), 2.5
            vehicle.DISTANCE_WANTED = float(vehicle.DISTANCE_WANTED) + vehicle.LENGTH - 5.0
        else:
            vehicle.LENGTH, vehicle.WIDTH = self.rng.uniform(4.2, 5.4), self.rng.uniform(1.7, 2.1)
        vehicle.vehicle_id = self.next_id
        self.styles[self.next_id] = style
        self.classes[self.next_id] = TRUCK_CLASS if truck else CAR_CLASS
        self.next_id += 1
        self.road.vehicles.append(vehicle)

    def admit_entries(self, time_s: float) -> None:
        """Poisson arrivals per lane; an arrival waits while the entry is blocked."""
        for lane in range(self.settings.lanes_count):
            if time_s < self.next_entry_s[lane]:
                continue
            # Vehicles half-way into this lane count too: their lane index is still the old one.
            lane_y = lane * self.settings.lane_width_m
            ahead = [v for v in self.road.vehicles
                     if abs(v.position[1] - lane_y) < self.settings.lane_width_m]
            nearest = min(ahead, key=lambda v: v.position[0], default=None)
            speed = None
            if nearest is not None:
                gap = nearest.position[0] - 0.5 * nearest.LENGTH - 7.0
                if gap < 10.0 + 1.5 * nearest.speed:
                    continue  # entry blocked: retry next frame
                speed = nearest.speed
            self.spawn(lane, 0.0, speed)
            self.next_entry_s[lane] = time_s + self.rng.exponential(1.0 / self.inflow_veh_per_s)

    def remove_exited(self) -> None:
        """Vehicles leave past the end; crashed ones leave at once, so that the
        recording holds driving, not wreckage (they are counted)."""
        end = self.settings.simulated_length_m - 20.0
        self.crashed += sum(v.crashed for v in self.road.vehicles)
        self.road.vehicles = [v for v in self.road.vehicles
                              if v.position[0] < end and not v.crashed]


def stop_reversing(vehicles: Any) -> None:
    """Clamp speeds at 0: highway-env's IDM brakes a stopped vehicle whose gap
    is below its jam distance into reverse (its MIN_SPEED is -40 m/s, and the
    clip only acts once below it), so congested traffic crept backwards at up
    to -3.2 m/s; real drivers stand still. A vehicle stopped this way records
    0 acceleration, not the braking it was denied."""
    for vehicle in vehicles:
        if vehicle.speed < 0.0:
            vehicle.speed = 0.0
            vehicle.action["acceleration"] = max(vehicle.action.get("acceleration", 0.0), 0.0)


def record_highway_traffic(
    settings: RecorderSettings, minutes: float, seed: int, progress: bool = False
) -> Trajectories:
    """Simulate ``minutes`` of traffic and return every vehicle on the recorded
    stretch at 10 Hz. The same settings and seed give the same table."""
    if not minutes > 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    section = _Section(settings, rng)
    section.populate()
    frames = int(round(minutes * 60.0 / FRAME_DT_S))
    dt = FRAME_DT_S / settings.substeps
    columns: dict[str, list[np.ndarray]] = {k: [] for k in (
        "vehicle_id", "frame", "s_m", "d_m", "speed_mps", "acceleration_mps2", "lane_id",
        "length_m", "width_m", "collided")}
    half_width = 0.5 * settings.lane_width_m
    for frame in tqdm(range(frames), desc="simulating", unit="frame", disable=not progress,
                      mininterval=1.0):
        if frame:
            for _ in range(settings.substeps):
                section.road.act()
                section.road.step(dt)
                stop_reversing(section.road.vehicles)
            section.remove_exited()
            section.admit_entries(frame * FRAME_DT_S)
        start = settings.lead_in_m
        vehicles = [v for v in section.road.vehicles
                    if start <= v.position[0] <= start + settings.road_length_m]
        if not vehicles:
            continue
        columns["vehicle_id"].append(np.array([v.vehicle_id for v in vehicles]))
        columns["frame"].append(np.full(len(vehicles), frame))
        columns["s_m"].append(np.array([v.position[0] - start for v in vehicles]))
        columns["d_m"].append(np.array([v.position[1] + half_width for v in vehicles]))
        columns["speed_mps"].append(np.array([v.speed for v in vehicles]))
        columns["acceleration_mps2"].append(
            np.array([v.action.get("acceleration", 0.0) for v in vehicles]))
        columns["lane_id"].append(np.array([v.lane_index[2] + 1 for v in vehicles]))
        columns["length_m"].append(np.array([v.LENGTH for v in vehicles]))
        columns["width_m"].append(np.array([v.WIDTH for v in vehicles]))
        columns["collided"].append(np.array([v.crashed for v in vehicles]))
    if section.crashed:
        warnings.warn(f"{section.crashed} simulated vehicle(s) crashed and were taken off the "
                      "road; their trajectories end at the crash", stacklevel=2)
    if not columns["frame"]:
        raise ValueError("the simulation recorded no vehicle on the section")
    data = {k: np.concatenate(v) for k, v in columns.items()}
    if settings.position_noise_m > 0:
        noise = rng.normal(0.0, settings.position_noise_m, size=(2, data["s_m"].size))
        data["s_m"] = data["s_m"] + noise[0]
        data["d_m"] = data["d_m"] + noise[1]
    table = pd.DataFrame({
        "vehicle_id": data["vehicle_id"],
        "frame": data["frame"],
        "time_s": data["frame"] * FRAME_DT_S,
        "s_m": data["s_m"],
        "d_m": data["d_m"],
        "speed_mps": data["speed_mps"],
        "acceleration_mps2": data["acceleration_mps2"],
        "lane_id": data["lane_id"],
        "length_m": data["length_m"],
        "width_m": data["width_m"],
        "vehicle_class": [section.classes[i] for i in data["vehicle_id"]],
        "driver_style": [section.styles[i] for i in data["vehicle_id"]],
    })
    trajectories = make_trajectories(table, settings.lanes)
    return with_preceding_following(trajectories)


def with_preceding_following(trajectories: Trajectories) -> Trajectories:
    """Fill NGSIM's Preceding / Following ids from the vehicles in the same lane."""
    from predictors.features import find_neighbours

    neighbours = find_neighbours(trajectories)
    table = trajectories.table.copy()
    table["preceding_id"] = neighbours.ids(table, "front")
    table["following_id"] = neighbours.ids(table, "rear")
    return make_trajectories(table, trajectories.lanes)
