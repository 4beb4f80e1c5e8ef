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
from planner.constraints import allocate_risk, gaussian_quantile, tightening
from planner.hybrid import HybridPlanner
from planner.messages import MANEUVERS, Decision, EgoState, Observation, PlannedTrajectory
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
    "Planner",
    "PlannerSettings",
    "allocate_risk",
    "constant_velocity_mpc",
    "gaussian_quantile",
    "oracle_intent_mpc",
    "tightening",
    "track_from_state",
]
