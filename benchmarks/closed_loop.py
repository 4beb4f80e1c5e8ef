"""Closed loop: the planner's share of an episode's wall time, and the 2-worker speedup.

overhead: the same seeded nominal episodes driven (a) by the bare simulator
(a constant action, no perception, no planner, no metrics) and (b) by the full
loop with the planner; reports both wall times per episode and the ratio.
speedup: the same evaluation with 1 and with 2 local workers.
Collision-rate targets come from ``lanechange compare`` runs (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import time
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", default="hybrid")
    parser.add_argument("--scenario", default="nominal")
    parser.add_argument("--episodes", type=int, default=4, help="episodes per measurement")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speedup-episodes", type=int, default=8)


def _bare_episode(world: Any, seed: int, duration_s: float) -> float:
    import numpy as np

    start = time.perf_counter()
    world.reset(seed)
    action = np.zeros(2)
    steps = int(round(duration_s * world.settings.decision_hz))
    for _ in range(steps):
        _, done = world.step(action)
        if done:
            break
    return time.perf_counter() - start


def run(args: argparse.Namespace) -> dict[str, Any]:
    from sims.baselines import ORACLE_PLANNERS, make_planner
    from sims.env import HighwayWorld, SimSettings
    from sims.episode import run_episode
    from sims.evaluate import EvaluationJob, episode_seeds, evaluate, single_threaded
    from sims.scenarios import load_scenario

    single_threaded()
    scenario = load_scenario(args.scenario)
    settings = SimSettings()
    world = HighwayWorld(scenario, settings)
    seeds = episode_seeds(args.seed, args.episodes)
    bare, full, planner_s = [], [], []
    for seed in seeds:
        bare.append(_bare_episode(world, seed, args.duration))
        result = run_episode(make_planner(args.planner), scenario, seed, settings=settings,
                             oracle=args.planner in ORACLE_PLANNERS,
                             duration_s=args.duration, world=world)
        full.append(result.wall_s)
        planner_s.append(sum(result.decision_ms) / 1000.0)
    bare_s, full_s, plan_s = (sum(x) / len(x) for x in (bare, full, planner_s))

    job = EvaluationJob(args.planner, scenario, episodes=args.speedup_episodes,
                        seed=args.seed, duration_s=args.duration)
    start = time.perf_counter()
    one = evaluate(job, workers=1)
    one_s = time.perf_counter() - start
    start = time.perf_counter()
    two = evaluate(job, workers=2)
    two_s = time.perf_counter() - start
    same = [r.outcome() for r in one] == [r.outcome() for r in two]
    return {
        "planner": args.planner,
        "scenario": scenario.name,
        "episodes": args.episodes,
        "episode_duration_s": args.duration,
        "bare_sim_wall_s_per_episode": bare_s,
        "closed_loop_wall_s_per_episode": full_s,
        "planner_wall_s_per_episode": plan_s,
        "wall_time_added": full_s / bare_s - 1.0,
        "planner_time_added": plan_s / bare_s,
        "target_wall_time_added_max": 0.25,
        "speedup_episodes": args.speedup_episodes,
        "one_worker_s": one_s,
        "two_workers_s": two_s,
        "speedup_2_workers": one_s / two_s,
        "target_speedup_min": 1.7,
        "same_results_1_vs_2_workers": same,
    }
