"""Baselines with the same Planner interface as the hybrid planner.

- :func:`constant_velocity_mpc`: the same MPC, constant-velocity keep-lane
  predictions, no intents, no interaction model.
- :func:`oracle_intent_mpc`: the hybrid planner fed the true intents
  (``observation.intents`` is required).
- :class:`IDMPlanner`: lane keeping with the Intelligent Driver Model.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from planner.base import Planner
from planner.hybrid import HybridPlanner
from planner.messages import Decision, Observation, PlannedTrajectory
from planner.settings import PlannerSettings
from predictors.intent import KeepLaneIntentModel


def constant_velocity_mpc(settings: PlannerSettings | None = None) -> HybridPlanner:
    """The MPC with constant-velocity, keep-lane predictions and no game model."""
    base = settings if settings is not None else PlannerSettings()
    no_game = dataclasses.replace(
        base, interaction=dataclasses.replace(base.interaction, enabled=False),
        # no intents at all: not even a lane change already under way
        intent=dataclasses.replace(base.intent, begun_probability=0.0))
    planner = HybridPlanner(no_game, KeepLaneIntentModel(), use_observation_intents=False)
    planner.name = "mpc-cv"
    return planner


def oracle_intent_mpc(settings: PlannerSettings | None = None) -> HybridPlanner:
    """The hybrid planner with the true intents handed in through the observation."""
    planner = HybridPlanner(settings, use_observation_intents=True,
                            require_observation_intents=True)
    planner.name = "mpc-oracle"
    return planner


@dataclasses.dataclass(frozen=True)
class IDMSettings:
    """Intelligent Driver Model parameters (Treiber et al. 2000, highway values)."""

    desired_speed_mps: float = 30.0  # [m/s]
    time_headway_s: float = 1.5  # [s]
    min_gap_m: float = 2.0  # [m] standstill gap
    max_acceleration_mps2: float = 2.0  # [m/s^2]
    comfort_braking_mps2: float = 3.0  # [m/s^2]
    max_braking_mps2: float = 6.0  # [m/s^2] output clip
    exponent: float = 4.0  # [-] free-road acceleration exponent
    horizon_s: float = 5.0  # [s] length of the reported trajectory
    dt_s: float = 0.2  # [s]


def idm_acceleration(speed_mps: float, gap_m: float, leader_speed_mps: float,
                     settings: IDMSettings) -> float:
    """IDM acceleration for a bumper gap (inf: free road)."""
    p = settings
    free = 1.0 - (speed_mps / p.desired_speed_mps) ** p.exponent
    if math.isinf(gap_m):
        return p.max_acceleration_mps2 * free
    dv = speed_mps - leader_speed_mps
    s_star = p.min_gap_m + max(0.0, speed_mps * p.time_headway_s + speed_mps * dv
                               / (2.0 * math.sqrt(p.max_acceleration_mps2
                                                  * p.comfort_braking_mps2)))
    acc = p.max_acceleration_mps2 * (free - (s_star / max(gap_m, 0.1)) ** 2)
    return float(np.clip(acc, -p.max_braking_mps2, p.max_acceleration_mps2))


class IDMPlanner(Planner):
    """Keeps its lane and follows the leader with the IDM; never changes lane."""

    name = "idm"

    def __init__(self, settings: IDMSettings | None = None) -> None:
        super().__init__()
        self.settings = settings if settings is not None else IDMSettings()

    def _plan(self, observation: Observation) -> Decision:
        ego, lanes, p = observation.ego, observation.lanes, self.settings
        lane = ego.lane_id
        gap, v_lead = math.inf, p.desired_speed_mps
        for track in observation.tracks:
            if int(lanes.lane_at(track.d)) != lane or track.s <= ego.s_m:
                continue
            g = track.s - ego.s_m - 0.5 * (track.length_m + ego.length_m)
            if g < gap:
                gap, v_lead = g, track.speed_mps
        t = p.dt_s * np.arange(int(round(p.horizon_s / p.dt_s)) + 1)
        s, v, a = np.empty(t.size), np.empty(t.size), np.empty(t.size)
        s[0], v[0] = ego.s_m, ego.speed_mps
        lead_s = ego.s_m + gap + 0.5 * ego.length_m  # bumper of the leader (inf if none)
        for k in range(t.size):
            g = lead_s + v_lead * t[k] - s[k] - 0.5 * ego.length_m
            a[k] = idm_acceleration(v[k], g, v_lead, p)
            if k + 1 < t.size:
                v[k + 1] = max(v[k] + a[k] * p.dt_s, 0.0)
                s[k + 1] = s[k] + 0.5 * (v[k] + v[k + 1]) * p.dt_s
        centre = float(lanes.lane_center_m(lane))
        trajectory = PlannedTrajectory(t, s, np.full(t.size, centre), v, a)
        return Decision(action="keep", target_lane_id=lane, trajectory=trajectory,
                        acceleration_mps2=float(a[0]), target_d_m=centre,
                        costs={"left": math.inf, "keep": 0.0, "right": math.inf},
                        solver_status={"keep": "idm"})
