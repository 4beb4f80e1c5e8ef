"""Lane-change decision planner: per-mode predictions of the others, a
Stackelberg model of the target-lane follower, one chance-constrained MPC per
manoeuvre, ranking by cost and the paper's factors.

    planner = HybridPlanner()            # or HybridPlanner(PlannerSettings.from_yaml(path))
    planner.reset(lanes)
    decision = planner.plan(Observation(ego, tracks, lanes, time_s))
"""

from __future__ import annotations

from planner.base import Planner
from planner.baselines import IDMPlanner, IDMSettings, constant_velocity_mpc, oracle_intent_mpc
from planner.hybrid import HybridPlanner
from planner.messages import MANEUVERS, Decision, EgoState, Observation, PlannedTrajectory
from planner.risk import PlanRiskModel, allocate_risk, monte_carlo_violation
from planner.scene import track_from_state
from planner.settings import (
    ChanceSettings,
    DecisionSettings,
    IntentSettings,
    InteractionSettings,
    MotionSettings,
    MPCSettings,
    PlannerSettings,
)

__all__ = [
    "MANEUVERS",
    "ChanceSettings",
    "Decision",
    "DecisionSettings",
    "EgoState",
    "HybridPlanner",
    "IDMPlanner",
    "IDMSettings",
    "IntentSettings",
    "InteractionSettings",
    "MPCSettings",
    "MotionSettings",
    "Observation",
    "PlannedTrajectory",
    "PlanRiskModel",
    "Planner",
    "PlannerSettings",
    "allocate_risk",
    "constant_velocity_mpc",
    "monte_carlo_violation",
    "oracle_intent_mpc",
    "track_from_state",
]
