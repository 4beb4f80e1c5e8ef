"""PlannerAgent in a plain highway-env loop: crashes, success rate and mean speed.

Episode k runs ``env.reset(seed=seed + k)`` of the env as gym.make builds it (its
own traffic, its own observation and action config: highway-fast-v0 decides at
1 Hz with DiscreteMetaAction), driven by ``sims.agent.PlannerAgent`` until the env
terminates (a crash) or truncates (its duration). Success is DiLu's metric, an
episode without a crash, with its Wilson 95 % interval; the mean speed is the
ego's ``info["speed"]`` averaged over every step of every episode.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="highway-fast-v0", help="a highway-env id")
    parser.add_argument("--planner", default="hybrid",
                        help="a PlannerAgent planner (hybrid, mpc-cv, idm-mobil, idm-keep)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")


def run(args: argparse.Namespace) -> dict[str, Any]:
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the env ids
    import numpy as np

    from sims.agent import PlannerAgent
    from sims.evaluate import single_threaded
    from sims.report import wilson_interval

    if args.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {args.episodes}")
    single_threaded()
    env = gym.make(args.env)
    base: Any = env.unwrapped  # highway-env's AbstractEnv: its config and action type
    agent = PlannerAgent(env, planner=args.planner)
    crash_seeds: list[int] = []
    speeds: list[float] = []
    episode_speeds: list[float] = []
    actions: Counter[str] = Counter()
    decision_ms: list[float] = []
    fallbacks = 0
    start = time.perf_counter()
    for k in range(args.episodes):
        seed = args.seed + k
        obs, info = env.reset(seed=seed)
        agent.reset()
        done = truncated = False
        these: list[float] = []
        while not (done or truncated):
            action = agent.act(obs)
            if isinstance(action, int | np.integer):
                actions[base.action_type.actions[int(action)]] += 1
            fallbacks += int(agent.last_decision is not None and agent.last_decision.fallback)
            obs, _, done, truncated, info = env.step(action)
            these.append(float(info["speed"]))
            if info["crashed"]:
                crash_seeds.append(seed)
                break
        speeds += these
        episode_speeds.append(float(np.mean(these)))
        decision_ms += [1000.0 * t for t in agent.planner.decision_times_s]
    wall = time.perf_counter() - start
    env.close()
    successes = args.episodes - len(crash_seeds)
    lo, hi = wilson_interval(successes, args.episodes)
    return {
        "env": args.env,
        "planner": args.planner,
        "episodes": args.episodes,
        "seeds": [args.seed, args.seed + args.episodes - 1],
        "decision_hz": float(base.config["policy_frequency"]),
        "crashes": len(crash_seeds),
        "crash_seeds": crash_seeds,
        "success_rate": successes / args.episodes,
        "success_rate_ci95": [lo, hi],
        "mean_speed_mps": float(np.mean(speeds)),
        "episode_mean_speed_mps": [round(v, 2) for v in episode_speeds],
        "fallbacks": fallbacks,
        "actions": dict(sorted(actions.items())),
        "decision_ms_p50": float(np.percentile(decision_ms, 50)),
        "decision_ms_p99": float(np.percentile(decision_ms, 99)),
        "wall_s_per_episode": wall / args.episodes,
    }
