"""The "planner as a highway-env agent" snippet of the README, run as a test so it
cannot rot."""

from __future__ import annotations

import pytest


def test_agent_example():
    pytest.importorskip("highway_env")
    import gymnasium as gym
    import highway_env  # noqa: F401 - registers the highway-env ids

    from sims.agent import PlannerAgent

    env = gym.make("highway-fast-v0")
    agent = PlannerAgent(env)  # reads the env's observation and action config
    obs, info = env.reset(seed=0)
    agent.reset()
    for _ in range(10):  # 10 of the episode's 30 decisions (1 Hz)
        obs, reward, done, truncated, info = env.step(agent.act(obs))
        if done or truncated:
            break
    print(info["crashed"], round(info["speed"], 1))  # False, the ego's speed
    decision = agent.last_decision  # the planner's last Decision
    print(decision.action, decision.target_lane_id, decision.costs)

    assert not info["crashed"] and not done
    assert 18.0 < info["speed"] < 31.0
    assert len(agent.planner.decision_times_s) == 10
    assert decision.target_lane_id in (1, 2, 3)
