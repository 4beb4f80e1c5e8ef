"""Small synthetic highway scenes for the planner tests."""

from __future__ import annotations

import numpy as np
import pytest

from planner import EgoState, HybridPlanner, Observation, track_from_state
from predictors.messages import IntentDistribution
from predictors.road import LaneLayout

LANE_WIDTH_M = 4.0


def intent(track_id: int, aggressiveness: float = 0.5,
           probabilities: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> IntentDistribution:
    return IntentDistribution(track_id, np.array(probabilities), aggressiveness)


def ego_in_lane(lanes: LaneLayout, lane_id: int, speed_mps: float = 25.0,
                s_m: float = 0.0) -> EgoState:
    return EgoState(s_m, float(lanes.lane_center_m(lane_id)), speed_mps, lane_id)


def car(track_id: int, s_m: float, lane_id: int, speed_mps: float, lanes: LaneLayout):
    return track_from_state(track_id, s_m, float(lanes.lane_center_m(lane_id)), speed_mps)


@pytest.fixture(scope="module")
def planner() -> HybridPlanner:
    """One planner (its QP built once) shared by a test module; tests reset it."""
    return HybridPlanner()


def plan_once(planner: HybridPlanner, lanes: LaneLayout, ego: EgoState, tracks, intents=None,
              time_s: float = 0.0):
    planner.reset(lanes)
    return planner.plan(Observation(ego, tuple(tracks), lanes, time_s, intents))


def simulate(planner: HybridPlanner, lanes: LaneLayout, ego: EgoState, tracks, steps: int,
             dt_s: float = 0.2, intents=None):
    """Closed loop on a kinematic world: the ego applies the acceleration command and
    follows the planned lateral path exactly (heading from its lateral speed), the others drive at
    constant speed in their lanes. Returns the decisions and the ego states."""
    planner.reset(lanes)
    tracks = list(tracks)
    decisions, egos = [], [ego]
    for k in range(steps):
        decision = planner.plan(Observation(ego, tuple(tracks), lanes, k * dt_s, intents))
        decisions.append(decision)
        speed = max(ego.speed_mps + decision.acceleration_mps2 * dt_s, 0.0)
        traj = decision.trajectory
        d = float(np.interp(dt_s, traj.t_s, traj.d_m))  # the plan's lateral path, followed
        lateral_speed = (d - ego.d_m) / dt_s
        ego = EgoState(ego.s_m + 0.5 * (ego.speed_mps + speed) * dt_s, d, speed,
                       int(lanes.lane_at(d)), acceleration_mps2=decision.acceleration_mps2,
                       heading_rad=float(np.arctan2(lateral_speed, max(speed, 1e-3))),
                       lateral_speed_mps=lateral_speed)
        egos.append(ego)
        tracks = [track_from_state(t.track_id, t.s + t.speed_mps * dt_s, t.d, t.speed_mps)
                  for t in tracks]
    return decisions, egos
