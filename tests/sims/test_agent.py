"""sims.agent.PlannerAgent: what it reads of a Kinematics observation, the actions it
returns, what it refuses, and a short seeded episode."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("highway_env")

from predictors.messages import Track  # noqa: E402
from predictors.tracking.highway_truth import true_states_from_road  # noqa: E402
from sims.agent import KinematicsLayout, PlannerAgent, resample_history, road_rows  # noqa: E402

LAYOUTS: dict[str, dict[str, Any]] = {
    "normalised relative (highway-fast-v0 default)": {"type": "Kinematics"},
    "absolute unnormalised": {"type": "Kinematics", "absolute": True, "normalize": False},
    "absolute, own features_range, no clip": {
        "type": "Kinematics", "absolute": True, "clip": False,
        "features_range": {"x": [-100, 100], "y": [-12, 12], "vx": [-40, 40], "vy": [-40, 40]}},
    "without presence": {"type": "Kinematics", "features": ["x", "y", "vx", "vy"]},
    "reordered features, heading, shuffled, see behind": {
        "type": "Kinematics", "features": ["vy", "heading", "x", "presence", "vx", "y"],
        "order": "shuffled", "see_behind": True, "vehicles_count": 8},
}


def _env(observation: dict[str, Any] | None = None, **config: Any) -> Any:
    if observation is not None:
        config["observation"] = observation
    return gym.make("highway-fast-v0", config=config)


def _truth(env: Any) -> tuple[np.ndarray, np.ndarray]:
    """The ego's and every other vehicle's (s, d, s_dot, d_dot) from the simulator."""
    base = env.unwrapped
    ego = base.vehicle
    others = true_states_from_road(base.road, ego).states
    return np.array([ego.position[0], ego.position[1] + 2.0, *ego.velocity]), others


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_observation_rows_are_the_true_road_states(name):
    env = _env(LAYOUTS[name])
    layout = KinematicsLayout.from_config(env.unwrapped.config["observation"], 3)
    obs, _ = env.reset(seed=3)
    seen_ahead = False
    for step in range(4):
        if step:
            obs, *_ = env.step(1)  # IDLE
        rows = road_rows(obs, layout, dead_reckoned_s_m=123.0)
        ego, others = _truth(env)
        # Float32 observations: millimetres after the (de)normalisation.
        np.testing.assert_allclose(rows.ego[1:], ego[1:], atol=2e-3)
        if rows.ego_s_observed:
            assert rows.ego[0] == pytest.approx(ego[0], abs=2e-3)
        else:  # x beyond the default 200 m range: clipped, the dead-reckoned s is used
            assert ego[0] > 199.0 and rows.ego[0] == 123.0
        assert rows.ego_heading_rad == pytest.approx(env.unwrapped.vehicle.heading, abs=1e-3)
        present = int(np.count_nonzero(np.any(obs != 0, axis=1))) - 1
        assert 1 <= rows.others.shape[0] <= present
        matched = set()
        for row in rows.others:
            # Relative to the ego: exact whether or not the ego's s was dead-reckoned.
            relative = row - rows.ego
            error = np.abs((others - ego) - relative).max(axis=1)
            k = int(np.argmin(error))
            assert error[k] < 5e-3, f"{name}: row {row} matches no vehicle"
            matched.add(k)
            seen_ahead |= relative[0] > 0
        assert len(matched) == rows.others.shape[0]
    assert seen_ahead
    env.close()


def test_a_1_hz_history_becomes_10_hz_rows_on_the_same_motion():
    t = np.arange(4.0)  # 1 Hz scans
    history = np.column_stack([t, 100.0 + 20.0 * t, 6.0 - 0.5 * t, np.full(4, 20.0),
                               np.full(4, -0.5)])
    covariance = np.broadcast_to(np.diag([0.01, 0.01, 0.01, 0.01]), (4, 4, 4)).copy()
    track = Track(7, history[-1, 1:], covariance[-1], history, history_covariance=covariance)
    tenth = resample_history(track)
    assert tenth.history.shape == (30, 5)  # 2.9 s back: the 30 rows the tracker keeps
    np.testing.assert_allclose(np.diff(tenth.history[:, 0]), 0.1)
    np.testing.assert_allclose(tenth.history[-1], history[-1])
    s_expected = 100.0 + 20.0 * tenth.history[:, 0]
    np.testing.assert_allclose(tenth.history[:, 1], s_expected)
    assert tenth.history_covariance is not None and tenth.history_covariance.shape == (30, 4, 4)
    np.testing.assert_array_equal(tenth.mean, track.mean)


def test_a_clipped_absolute_ego_is_an_error():
    layout = KinematicsLayout.from_config({"type": "Kinematics", "absolute": True}, 3)
    obs = np.zeros((5, 5), dtype=np.float32)
    obs[0] = [1.0, 1.0, 0.5, 0.3, 0.0]  # x clipped at +1
    with pytest.raises(ValueError, match=r"ego's x .*clipped"):
        road_rows(obs, layout)


def test_meta_actions_replay_the_ego_set_points():
    """The agent keeps the MDPVehicle's hidden target lane and speed set-point from the
    actions it sent; compare with the simulator's."""
    env = _env()
    agent = PlannerAgent(env)
    obs, _ = env.reset(seed=1)
    agent.reset()
    labels = set()
    for _ in range(8):
        action = agent.act(obs)
        assert env.action_space.contains(action)
        labels.add(env.unwrapped.action_type.actions[action])
        obs, _, done, truncated, info = env.step(action)
        vehicle = env.unwrapped.vehicle
        assert agent.actions.target_lane_id == vehicle.target_lane_index[2] + 1
        assert agent.actions.target_speeds_mps[agent.actions.speed_index] == \
            vehicle.target_speed
        assert not info["crashed"]
        if done or truncated:
            break
    assert labels - {"IDLE"}  # it did more than cruise
    env.close()


@pytest.mark.parametrize("axes, frequency_hz", [({}, 5), ({"lateral": False}, 5), ({}, 1)])
def test_continuous_actions_in_the_env_ranges(axes, frequency_hz):
    env = _env(None, policy_frequency=frequency_hz, action={
        "type": "ContinuousAction", "acceleration_range": [-6.0, 4.0], **axes})
    agent = PlannerAgent(env, planner="mpc-cv")
    obs, _ = env.reset(seed=2)
    agent.reset()
    for _ in range(10):
        action = agent.act(obs)
        assert action.shape == env.action_space.shape
        assert np.all(np.abs(action) <= 1.0)
        obs, _, done, truncated, info = env.step(action)
        assert not info["crashed"]
    # Accelerations are normalised on the config's range: -6 -> -1, 4 -> +1.
    decision = agent.last_decision
    expected = np.clip(2 * (decision.acceleration_mps2 + 6.0) / 10.0 - 1, -1, 1)
    assert action[0] == pytest.approx(expected)
    # Steering keeps the ego on the road, inside a lane.
    d = env.unwrapped.vehicle.position[1] + 2.0
    assert 0.5 < d < 11.5
    env.close()


def _fake_env(**config: Any) -> Any:
    base = {"lanes_count": 3, "policy_frequency": 1, "observation": {"type": "Kinematics"},
            "action": {"type": "DiscreteMetaAction"}}
    return SimpleNamespace(unwrapped=SimpleNamespace(config={**base, **config}))


@pytest.mark.parametrize("config, message", [
    ({"observation": {"type": "OccupancyGrid"}}, "'OccupancyGrid'"),
    ({"observation": {"type": "GrayscaleObservation"}}, "'GrayscaleObservation'"),
    ({"observation": {"type": "TimeToCollision"}}, "'TimeToCollision'"),
    ({"observation": {"type": "Kinematics", "features": ["presence", "x", "y", "vx"]}},
     r"lacks \['vy'\]"),
    ({"action": {"type": "DiscreteAction"}}, "'DiscreteAction'"),
    ({"action": {"type": "ContinuousAction", "dynamical": True}}, "dynamical"),
    ({"lanes_count": None}, "lanes_count"),
])
def test_unusable_env_configs_are_refused_at_construction(config, message):
    env = _fake_env(**config)
    if config.get("lanes_count", 3) is None:
        del env.unwrapped.config["lanes_count"]
    with pytest.raises(ValueError, match=message):
        PlannerAgent(env, planner="idm-keep")


def test_the_oracle_and_unknown_planners_are_refused():
    with pytest.raises(ValueError, match="oracle"):
        PlannerAgent(_fake_env(), planner="mpc-oracle")
    with pytest.raises(ValueError, match="'nope'"):
        PlannerAgent(_fake_env(), planner="nope")


def test_a_short_seeded_episode_repeats_and_tracks_the_truth():
    env = _env()

    def episode() -> tuple[list[int], list[float]]:
        agent = PlannerAgent(env)
        obs, _ = env.reset(seed=4)
        agent.reset()
        actions, errors = [], []
        for _ in range(6):
            actions.append(int(agent.act(obs)))
            ego, others = _truth(env)
            for track in agent.last_tracks:
                # Every track sits on a real vehicle (0.1 m: the tracker's filtering).
                relative = track.mean - agent.last_rows.ego
                errors.append(float(np.abs((others - ego) - relative).max(axis=1).min()))
            obs, _, done, truncated, info = env.step(actions[-1])
            assert not info["crashed"]
        assert agent.last_tracks and len(agent.planner.decision_times_s) == 6
        return actions, errors

    first, errors = episode()
    assert first == episode()[0]
    assert max(errors) < 0.5
    env.close()


def test_meta_actions_change_lane_when_the_plan_s_lateral_move_begins():
    """A plan that passes a car in the target lane for 2 s before it moves over keeps its
    lane until then (seed 9 of `bench agent`: LANE_RIGHT sent at once cut in beside it)."""
    from planner.messages import EgoState
    from sims.agent import MetaActions
    from tests.sims._decisions import lane_change_decision

    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=25.0, lane_id=2)
    actions = MetaActions({"type": "DiscreteMetaAction"}, lanes_count=3, period_s=1.0)
    assert actions.act(lane_change_decision(2.0), ego) == actions.index["IDLE"]
    assert actions.target_lane_id == 2
    assert actions.act(lane_change_decision(0.0), ego) == actions.index["LANE_RIGHT"]
    assert actions.target_lane_id == 3
    # no delay: sent at once whatever the path (IDM/MOBIL's plan holds d on the target
    # lane's centre from the start)
    actions.reset()
    flat = lane_change_decision(0.0)
    flat = replace(flat, trajectory=replace(flat.trajectory, d_m=np.full(26, 10.0)))
    assert actions.act(flat, ego) == actions.index["LANE_RIGHT"]
