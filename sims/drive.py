"""A planner's Decision -> a highway-env action.

:class:`ContinuousDriver` turns the decision's acceleration and planned lateral
path into highway-env's ContinuousAction (both axes normalised to [-1, 1]):
the lateral controller previews the planned ``d`` a little ahead, commands the
lateral speed that reaches it, turns that into a heading reference and the
heading error into a steering angle through highway-env's kinematic bicycle
(``yaw rate = v sin(beta) / (L / 2)``, ``tan(beta) = tan(delta) / 2``).

:class:`MetaDriver` maps the same decision onto DiscreteMetaAction's five
meta-actions, for comparison with the usual highway-env agents.

Both take the decision's age: a loop that plans less often than it steps
(``SimSettings.planner_hz``) follows the last plan where it is now, ``age_s`` after
it was made: the plan's acceleration one loop step past that age (the jerk-limited
profile the planner's own command samples at age 0) and its lateral path previewed
from that age, not a stale first command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.messages import Decision, EgoState


@dataclass(frozen=True)
class LateralControllerSettings:
    preview_s: float = 0.5  # [s] how far ahead on the plan the lateral speed aims
    max_lateral_speed_mps: float = 2.5  # [m/s] a brisk but comfortable lane change (~2 s)
    heading_time_constant_s: float = 0.2  # [s] highway-env's TAU_HEADING
    max_heading_rad: float = math.pi / 8  # [rad] cap of the heading reference
    max_steering_rad: float = math.pi / 4  # [rad] ContinuousAction's default steering range

    def __post_init__(self) -> None:
        if min(self.preview_s, self.max_lateral_speed_mps, self.heading_time_constant_s) <= 0:
            raise ValueError("lateral controller preview, speed and time constant must be > 0")


def planned_d_at(decision: Decision, t_s: float) -> float:
    """The decision's planned lateral position [m] ``t_s`` from now (the target_d_m
    when the trajectory is empty)."""
    traj = decision.trajectory
    if traj.t_s.size < 2:
        return float(decision.target_d_m)
    return float(np.interp(t_s, traj.t_s, traj.d_m))


def lane_change_due(decision: Decision, age_s: float) -> bool:
    """Whether the plan's lateral move has started ``age_s`` after ``decision`` was made
    (``Decision.lateral_delay_s``, 0 but for a gap candidate that first drops back or
    passes a car in the target lane). DiscreteMetaAction's LANE_LEFT / LANE_RIGHT steer at
    once, so a meta-action driver sends them only then; a lane change begun, an abort and
    any other planner's move are due at once. (1e-9 s of slack: a delay counted down on a
    clock of summed steps can end at 1e-15 s where it means 0.)"""
    return age_s + 1e-9 >= decision.lateral_delay_s


def planned_acceleration_at(decision: Decision, t_s: float) -> float:
    """The decision's planned acceleration [m/s^2] ``t_s`` after it was made (its
    acceleration_mps2 when the trajectory is empty). The plan's jerk is piecewise
    constant, so the linear interpolation is its exact acceleration."""
    traj = decision.trajectory
    if traj.t_s.size < 2:
        return float(decision.acceleration_mps2)
    return float(np.interp(t_s, traj.t_s, traj.acceleration_mps2))


def steering_angle(ego: EgoState, target_d_m: float, settings: LateralControllerSettings,
                   preview_s: float | None = None) -> float:
    """Steering angle [rad] bringing the ego from ``ego.d_m`` towards ``target_d_m``
    reached ``preview_s`` from now (d grows to the right; so do heading and steering)."""
    preview = settings.preview_s if preview_s is None else preview_s
    speed = max(ego.speed_mps, 1.0)
    lateral_speed = _clip((target_d_m - ego.d_m) / preview,
                          -settings.max_lateral_speed_mps, settings.max_lateral_speed_mps)
    heading_ref = _clip(np.arcsin(_clip(lateral_speed / speed, -1.0, 1.0)),
                        -settings.max_heading_rad, settings.max_heading_rad)
    yaw_rate = (heading_ref - ego.heading_rad) / settings.heading_time_constant_s
    slip = np.arcsin(_clip(0.5 * ego.length_m * yaw_rate / speed, -1.0, 1.0))
    delta = np.arctan(2.0 * np.tan(slip))
    return float(_clip(delta, -settings.max_steering_rad, settings.max_steering_rad))


def _clip(value: Any, low: float, high: float) -> Any:
    """np.clip of one number (NaN stays NaN), without its array machinery: the loop
    steers every step."""
    return min(max(value, low), high)


class ContinuousDriver:
    """Decision -> ContinuousAction ``[acceleration, steering]`` in [-1, 1]^2.

    acceleration_range_mps2 and steering_range_rad must be the ones the
    environment's ContinuousAction was built with.
    """

    def __init__(self, acceleration_range_mps2: tuple[float, float],
                 steering_range_rad: tuple[float, float] = (-math.pi / 4, math.pi / 4),
                 settings: LateralControllerSettings | None = None, dt_s: float = 0.1) -> None:
        self.acceleration_range = acceleration_range_mps2
        self.steering_range = steering_range_rad
        self.settings = settings or LateralControllerSettings()
        self.dt_s = dt_s

    def act(self, decision: Decision, ego: EgoState, age_s: float = 0.0) -> np.ndarray:
        """The action for the next loop step, ``age_s`` after ``decision`` was made."""
        if age_s > 0.0:
            acceleration = planned_acceleration_at(decision, age_s + self.dt_s)
        else:
            acceleration = float(decision.acceleration_mps2)
        # Never brake below standstill within one step (the kinematic model would reverse).
        acceleration = max(acceleration, -ego.speed_mps / self.dt_s)
        target = planned_d_at(decision, age_s + self.settings.preview_s)
        steering = steering_angle(ego, target, self.settings)
        return np.array([_normalise(acceleration, self.acceleration_range),
                         _normalise(steering, self.steering_range)])


def _normalise(value: float, bounds: tuple[float, float]) -> float:
    low, high = bounds
    return float(_clip(2.0 * (value - low) / (high - low) - 1.0, -1.0, 1.0))


META_ACTIONS: dict[str, int] = {"LANE_LEFT": 0, "IDLE": 1, "LANE_RIGHT": 2, "FASTER": 3,
                                "SLOWER": 4}
"""DiscreteMetaAction.ACTIONS_ALL, inverted."""


class MetaDriver:
    """Decision -> DiscreteMetaAction index.

    A target lane other than the vehicle's own target lane becomes LANE_LEFT /
    LANE_RIGHT once the plan's lateral move is due (:func:`lane_change_due`);
    otherwise the planned speed ``lookahead_s`` ahead against the vehicle's speed
    set-point gives FASTER / SLOWER beyond ``speed_band_mps``.
    """

    def __init__(self, lookahead_s: float = 1.0, speed_band_mps: float = 2.5) -> None:
        self.lookahead_s = lookahead_s
        self.speed_band_mps = speed_band_mps

    def act(self, decision: Decision, ego: EgoState, vehicle: Any, age_s: float = 0.0) -> int:
        """The meta-action for the next loop step, ``age_s`` after ``decision`` was made."""
        target_index = int(getattr(vehicle, "target_lane_index", (0, 0, ego.lane_id - 1))[2])
        wanted = decision.target_lane_id - 1
        direction = (wanted > target_index) - (wanted < target_index)
        if direction and lane_change_due(decision, age_s):
            return META_ACTIONS["LANE_LEFT" if direction < 0 else "LANE_RIGHT"]
        traj = decision.trajectory
        planned = (float(np.interp(age_s + self.lookahead_s, traj.t_s, traj.speed_mps))
                   if traj.t_s.size >= 2 else ego.speed_mps + decision.acceleration_mps2)
        set_point = float(getattr(vehicle, "target_speed", ego.speed_mps))
        if planned > set_point + self.speed_band_mps:
            return META_ACTIONS["FASTER"]
        if planned < set_point - self.speed_band_mps:
            return META_ACTIONS["SLOWER"]
        return META_ACTIONS["IDLE"]
