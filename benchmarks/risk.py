"""The planner's risk bound checked by Monte Carlo on recorded dense highway-env scenes.

The scenes are those of ``lanechange bench planner`` (highway-v0, IDM/MOBIL
traffic, the ego in the middle of the pack, >= ``--min-vehicles`` in range),
planned in recorded order with the shipped intent model. For every ``--every``-th
scene whose decision is not the fallback, the returned plan is executed against
``--samples`` draws of everyone's motion from the planner's own predictive model
(planner.risk: modes by their probabilities, the tracker covariance and an unknown
acceleration longitudinally, a bounded lateral factor; the target-lane follower's
assumed response included), and every gap promise the plan makes is checked at
every step of the horizon. Figures: the largest and mean violation probability
against the budget, and how far the target-lane follower's best response to each
returned plan is from the response that plan assumed (every feasible candidate).
Decisions with nothing feasible (the fallback, best-effort plans, plans over the
budget because of modes no plan avoids) keep no bound and are counted, not sampled.
"""

from __future__ import annotations

import argparse
import math
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from benchmarks.planner import add_arguments as scene_arguments

    scene_arguments(parser)
    parser.set_defaults(episodes=3, duration_s=20.0)
    parser.add_argument("--samples", type=int, default=10_000,
                        help="Monte Carlo draws per scene")
    parser.add_argument("--every", type=int, default=4,
                        help="check every N-th planned scene (all are planned)")
    parser.add_argument("--mc-seed", type=int, default=0, help="seed of the Monte Carlo draws")


def check_arguments(args: argparse.Namespace) -> None:
    if args.samples < 100 or args.every < 1:
        raise ValueError(f"--samples must be >= 100 and --every >= 1, got {args.samples} "
                         f"and {args.every}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np
    from tqdm import tqdm

    from benchmarks.planner import DT_S, record_dense_episode
    from planner import HybridPlanner, Observation, PlannerSettings
    from planner.risk import monte_carlo_violation
    from predictors.road import HIGHWAY_ENV_LANE_WIDTH_M, LaneLayout

    check_arguments(args)
    settings = (PlannerSettings.from_yaml(args.config) if args.config
                else PlannerSettings.from_yaml())
    lanes = LaneLayout.uniform(4, HIGHWAY_ENV_LANE_WIDTH_M)
    episodes = [record_dense_episode(args, args.seed + k, lanes) for k in range(args.episodes)]
    intent_model: Any = None
    if args.intent == "learned":
        from predictors.intent import load_default_intent_model

        intent_model = load_default_intent_model(settings.intent.model_precision)
    planner = HybridPlanner(settings, intent_model=intent_model)
    rng = np.random.default_rng(args.mc_seed)
    rates: list[float] = []
    bounds: list[float] = []
    branched: list[float] = []  # rates of plans that leave a cut-in to a braking branch
    response_errors: list[float] = []
    fallbacks = planned = best_efforts = unconverged = 0
    over_budget_bounds: list[float] = []
    total = sum(len(e) for e in episodes)
    with tqdm(total=total, desc="risk", unit="scene", disable=None) as progress:
        for episode in episodes:
            planner.reset(lanes)
            if hasattr(intent_model, "reset"):
                intent_model.reset()
            for k, (ego, tracks) in enumerate(episode):
                decision = planner.plan(Observation(ego, tracks, lanes, k * DT_S))
                progress.update()
                for candidate in planner.last_candidates.values():
                    if candidate.feasible and math.isfinite(candidate.follower_acceleration_mps2):
                        response_errors.append(abs(candidate.follower_response_mps2
                                                   - candidate.follower_acceleration_mps2))
                        unconverged += int(not candidate.game_converged)
                chosen = planner.last_candidates.get(decision.action)
                if decision.best_effort and chosen is not None and chosen.over_budget:
                    over_budget_bounds.append(chosen.risk_bound)
                if decision.fallback or decision.best_effort:
                    fallbacks += int(decision.fallback)
                    best_efforts += int(decision.best_effort)
                    continue
                planned += 1
                if planned % args.every:
                    continue
                model = planner.last_candidates[decision.action].risk_model
                if model is None:
                    continue
                rates.append(monte_carlo_violation(model, args.samples, rng))
                bounds.append(model.bound)
                if (model.branch_step >= 0).any():
                    branched.append(rates[-1])
    if not rates:
        raise ValueError("no scene had a feasible plan: nothing to check")
    budget = settings.chance.risk_budget
    r = np.asarray(rates)
    return {
        "scenes": len(rates),
        "samples_per_scene": args.samples,
        "risk_budget": budget,
        "max_violation_probability": float(r.max()),
        "mean_violation_probability": float(r.mean()),
        "scenes_over_budget": int((r > budget).sum()),
        # plans that leave an unlikely cut-in to a braking branch (planner.contingency):
        # their draws follow the branch when that cut-in comes
        "scenes_with_branches": len(branched),
        "max_violation_probability_with_branches": max(branched) if branched else None,
        "max_bound": float(max(bounds)),
        "follower_response_error_mps2_max": (float(max(response_errors))
                                             if response_errors else 0.0),
        "candidates_with_follower": len(response_errors),
        "games_not_converged": unconverged,
        "scenes_planned": planned,
        "fallbacks": fallbacks,
        # nothing feasible: the lane's least-violation plan (no bound kept) or, when every
        # manoeuvre meets modes no plan avoids, the least bound (above the budget)
        "best_effort_plans": best_efforts,
        "over_budget_plans": len(over_budget_bounds),
        "over_budget_bound_max": max(over_budget_bounds) if over_budget_bounds else None,
        "intent": args.intent,
    }
