"""highway-env's own IDM/MOBIL ego on a native-traffic scenario, straight through gym.

The reference that ``idm-mobil`` on native traffic must reproduce: the scenario's
environment is built with ``gym.make`` and its config alone, the ego is replaced by
highway-env's :class:`IDMVehicle` (``create_from``: same position, speed and lane),
and the episode is stepped with ``env.step`` until it terminates or truncates. No
project code drives, senses or re-parameterises anything. The episode seeds are
those of ``lanechange evaluate --seed S`` (:func:`sims.evaluate.episode_seeds`),
so the two can be paired seed by seed.

``--policy full-braking`` measures what no planner can avoid instead: the ego
brakes at the closed loop's full 8 m/s^2 from t = 0 and holds its lane for
``--horizon`` seconds (2 s); every other vehicle starts ahead of the ego, so
braking has no rear risk, and a crash then was fixed by the spawn. (highway-env's
kinematics would let a swerve of several g escape some of them; no real car can.)

``--loop-rate`` runs the environment at the closed loop's 10 Hz (policy and
simulation) instead of the environment's own frequencies (highway-v0: 1 Hz policy,
15 Hz simulation), to separate the effect of the integration step from the rest.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="peers/dilu_5lanes_density3",
                        help="a scenario with traffic: {native: true}")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0, help="base seed, as in evaluate")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--loop-rate", action="store_true",
                        help="simulate at the closed loop's 10 Hz, not the env's own rate")
    parser.add_argument("--policy", choices=POLICIES, default="idm",
                        help="idm: highway-env's IDM/MOBIL ego; full-braking: the "
                        "unavoidable-start bound")
    parser.add_argument("--horizon", type=float, default=2.0,
                        help="seconds the full-braking ego is watched [s]")


POLICIES: tuple[str, ...] = ("idm", "full-braking")
FULL_BRAKING_MPS2 = 8.0  # [m/s^2] the closed loop's hardest braking (a full stop on dry road)


def full_braking_episode(env_id: str, config: dict[str, Any], seed: int,
                         horizon_s: float) -> tuple[bool, float]:
    """(crashed within ``horizon_s``, mean speed) of an ego braking at
    :data:`FULL_BRAKING_MPS2` in its lane from the first step."""
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the environments

    action = {"type": "ContinuousAction", "longitudinal": True, "lateral": False,
              "acceleration_range": [-FULL_BRAKING_MPS2, 0.0], "speed_range": [0.0, 40.0]}
    env = gym.make(env_id, config={**config, "action": action})
    try:
        env.reset(seed=seed)
        base: Any = env.unwrapped
        speeds = [float(base.vehicle.speed)]
        steps = int(round(horizon_s * base.config["policy_frequency"]))
        for _ in range(max(steps, 1)):
            _, _, done, truncated, _ = env.step(np.array([-1.0]))
            speeds.append(float(base.vehicle.speed))
            if done or truncated:
                break
        return bool(base.vehicle.crashed), float(np.mean(speeds))
    finally:
        env.close()


def native_idm_episode(env_id: str, config: dict[str, Any], seed: int) -> tuple[bool, float]:
    """One episode of highway-env's IDM/MOBIL ego: (crashed, mean speed [m/s])."""
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the environments
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make(env_id, config=config)
    try:
        env.reset(seed=seed)
        base: Any = env.unwrapped
        ego = IDMVehicle.create_from(base.vehicle)
        base.road.vehicles[base.road.vehicles.index(base.vehicle)] = ego
        base.controlled_vehicles = [ego]
        base.action_type.controlled_vehicle = ego
        speeds = [float(ego.speed)]
        done = truncated = False
        while not (done or truncated):
            # IDMVehicle.act ignores the action: IDM and MOBIL decide
            _, _, done, truncated, _ = env.step(1)
            speeds.append(float(ego.speed))
        return bool(ego.crashed), float(np.mean(speeds))
    finally:
        env.close()


def _episode(task: tuple[str, str, dict[str, Any], int, float]) -> tuple[bool, float]:
    policy, env_id, config, seed, horizon_s = task
    if policy == "full-braking":
        return full_braking_episode(env_id, config, seed, horizon_s)
    return native_idm_episode(env_id, config, seed)


def run(args: argparse.Namespace) -> dict[str, Any]:
    from sims.cli import CommandError
    from sims.evaluate import episode_seeds
    from sims.report import wilson_interval
    from sims.scenarios import load_scenario

    scenario = load_scenario(args.scenario)
    if not scenario.native_traffic:
        raise CommandError(f"--scenario {args.scenario}: the reference needs native traffic "
                           "(traffic: {native: true})")
    if args.episodes < 1 or args.workers < 1:
        raise CommandError("--episodes and --workers must be at least 1")
    if not args.horizon > 0:
        raise CommandError(f"--horizon must be positive, got {args.horizon}")
    config = dict(scenario.env_config)
    if args.loop_rate:
        config.update(policy_frequency=10, simulation_frequency=10)
    seeds = episode_seeds(args.seed, args.episodes)
    tasks = [(args.policy, scenario.env_id, config, s, args.horizon) for s in seeds]
    if args.workers == 1:
        outcomes = [_episode(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            outcomes = list(pool.map(_episode, tasks))
    crashes = sum(c for c, _ in outcomes)
    n = len(outcomes)
    lo, hi = wilson_interval(n - crashes, n)
    return {
        "reference": ("highway-env IDMVehicle ego (gym.make, env.step)" if args.policy == "idm"
                      else f"ego braking at {FULL_BRAKING_MPS2:g} m/s^2 from t = 0 for "
                      f"{args.horizon:g} s"),
        "scenario": scenario.name, "env_id": scenario.env_id, "env_config": config,
        "episodes": n, "seed": args.seed, "collisions": int(crashes),
        "success_rate": (n - crashes) / n, "success_rate_ci95": [lo, hi],
        "mean_speed": float(np.mean([v for _, v in outcomes])),
        "crashed_seeds": [s for s, (c, _) in zip(seeds, outcomes, strict=True) if c],
    }
