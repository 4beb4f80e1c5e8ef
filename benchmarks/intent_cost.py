"""What the learned intents cost the plan: the lane-change modes it must respect, real or not.

The hybrid planner drives ``--episodes`` of ``--scenario`` with the shipped intent
model while its observations carry the true intents (the oracle's), which it
ignores. At every decision, for the keep candidate, each lane-change mode of a
nearby car that reached the risk budget is counted: constrained (the plan must
respect it; "branched" when only until it would show, then by a braking branch,
planner.contingency) or charged (left unconstrained, paid from the budget), and whether the
car's true intent is that lane change (a hit) or not (a false alarm). A false
alarm that is constrained is a constraint mpc-oracle does not have: where the
hybrid trails the oracle, these are what its prediction misses.
"""

from __future__ import annotations

import argparse
from typing import Any

DEFAULT_SCENARIO = "configs/scenarios/peers/dilu_5lanes_density3.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help="a name in configs/scenarios/ or a scenario YAML")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")


def check_arguments(args: argparse.Namespace) -> None:
    from sims.scenarios import load_scenario

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    load_scenario(args.scenario)  # an unknown scenario is named before any work


def run(args: argparse.Namespace) -> dict[str, Any]:
    import numpy as np
    from tqdm import tqdm

    from planner import HybridPlanner, PlannerSettings
    from sims.baselines import default_intent_model
    from sims.episode import run_episode
    from sims.scenarios import load_scenario

    check_arguments(args)
    scenario = load_scenario(args.scenario)
    settings = PlannerSettings.from_yaml()
    planner = HybridPlanner(settings, default_intent_model(settings.intent.model_precision),
                            use_observation_intents=False)
    # branched: constrained, but left to a braking branch after the move would show
    # (planner.contingency): the plan respects it only until then
    counts = {"constrained_hit": 0, "constrained_false_alarm": 0, "charged_hit": 0,
              "charged_false_alarm": 0, "branched_hit": 0, "branched_false_alarm": 0}
    decisions = 0

    def count(world: Any, observation: Any, decision: Any) -> None:
        nonlocal decisions
        decisions += 1
        keep = planner.last_candidates.get("keep")
        truth = observation.intents or {}
        if keep is None or keep.allocation is None or keep.risk_model is None:
            return
        allocation = keep.allocation
        for i, track_id in enumerate(keep.risk_model.track_ids):
            if track_id not in truth:
                continue
            true_mode = int(np.argmax(truth[track_id].probabilities))
            for mode in (0, 2):  # left, right
                kind = ("constrained" if allocation.constrained[i, mode]
                        else "charged" if allocation.charged[i, mode] else None)
                outcome = "hit" if true_mode == mode else "false_alarm"
                if kind is not None:
                    counts[f"{kind}_{outcome}"] += 1
                if kind == "constrained" and keep.risk_model.branch_step[i, mode] >= 0:
                    counts[f"branched_{outcome}"] += 1

    for k in tqdm(range(args.episodes), desc="intent-cost", unit="episode", disable=None):
        run_episode(planner, scenario, args.seed + k, episode=k, oracle=True, on_step=count)
    constrained = counts["constrained_hit"] + counts["constrained_false_alarm"]
    return {
        **counts,
        "decisions": decisions,
        "episodes": args.episodes,
        "scenario": scenario.name,
        # the share of the lane-change modes the keep plan respects that are real
        "constrained_precision": counts["constrained_hit"] / constrained if constrained else None,
    }
