"""The seeded highway-env traffic the tracker and planner benchmarks run on."""

from __future__ import annotations

from typing import Any


def seeded_highway(lanes_count: int, vehicles: int, density: float, seed: int,
                   dt_s: float) -> tuple[Any, Any, Any]:
    """highway-v0 stepped at 1 / dt_s Hz with every vehicle, the controlled one
    too, driven by highway-env's IDM/MOBIL; returns (env, road, ego) with the ego
    the vehicle in the middle of the pack, so that traffic surrounds it. The
    caller closes env."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-v0)
    import numpy as np
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make("highway-v0", config={
        "lanes_count": lanes_count,
        "vehicles_count": vehicles,
        "vehicles_density": density,
        "simulation_frequency": int(round(1 / dt_s)),
        "policy_frequency": int(round(1 / dt_s)),
    })
    env.reset(seed=seed)
    road = env.unwrapped.road  # type: ignore[attr-defined]
    controlled = env.unwrapped.vehicle  # type: ignore[attr-defined]
    road.vehicles[road.vehicles.index(controlled)] = IDMVehicle.create_from(controlled)
    xs = np.array([v.position[0] for v in road.vehicles])
    return env, road, road.vehicles[int(np.argsort(xs)[xs.size // 2])]
