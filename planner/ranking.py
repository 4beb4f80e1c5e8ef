"""The rank stage: feasible candidates scored by their MPC cost and the paper's
incentive, safety and tolerance factors, with a price on changing the plan."""

from __future__ import annotations

import math
from collections.abc import Mapping

from planner.candidates import CandidatePlan
from planner.settings import DecisionSettings


def candidate_scores(plans: Mapping[str, CandidatePlan], factors: Mapping[str, Mapping[str, float]],
                     lane_now: int, committed_lane: int | None, settings: DecisionSettings
                     ) -> dict[str, float]:
    """Score per manoeuvre, lower is better; inf where infeasible. A lane change
    gains its incentive, pays for an unsafe target-lane follower and for leaving a
    tolerable leader (eq. 3-5); changing the committed target costs
    ``lane_change_penalty`` (starting a lane change, or giving one up: its start is sunk)."""
    d = settings
    scores: dict[str, float] = {}
    for m, plan in plans.items():
        if not plan.feasible:
            scores[m] = math.inf
            continue
        f = factors[m]
        score = plan.cost / d.cost_scale
        if plan.target_lane_id != lane_now:
            score += (- d.weight_incentive * f["incentive"]
                      + d.weight_safety * (1.0 - f["safety"])
                      + d.weight_tolerance * f["tolerance"])
        if plan.target_lane_id != committed_lane:
            score += d.lane_change_penalty
        scores[m] = score
    return scores


def choose(plans: Mapping[str, CandidatePlan], scores: Mapping[str, float],
           committed_lane: int | None, hysteresis: float) -> str | None:
    """The best feasible manoeuvre, or the committed one while it is feasible and
    within ``hysteresis`` of the best (no flip-flop); None when none is feasible.
    Ties go to the order of ``plans`` (left, keep, right)."""
    feasible = [m for m, p in plans.items() if p.feasible]
    if not feasible:
        return None
    best = min(feasible, key=lambda m: scores[m])
    committed = next((m for m, p in plans.items() if p.target_lane_id == committed_lane), None)
    if committed is not None and plans[committed].feasible and (
            scores[committed] <= scores[best] + hysteresis):
        return committed
    return best
