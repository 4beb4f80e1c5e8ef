"""The loop planning less often than it steps (SimSettings.planner_hz): the steps between
two planner calls follow the last plan at its age, and perception keeps its 10 Hz."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.messages import Decision, EgoState, Observation, PlannedTrajectory
from sims.baselines import make_planner
from sims.drive import ContinuousDriver, MetaDriver, lane_change_due, planned_acceleration_at
from sims.env import HighwayWorld, SimSettings
from sims.episode import run_episode
from sims.perception import Perception
from sims.scenarios import Scenario, load_scenario
from tests.sims._decisions import lane_change_decision


@pytest.fixture(scope="module")
def light() -> Scenario:
    nominal = load_scenario("nominal")
    return replace(nominal, name="light",
                   env_config={**nominal.env_config, "vehicles_count": 15})


def _ramp_decision() -> Decision:
    """A plan whose acceleration ramps from 0 to 2 m/s^2 over the first second (jerk
    2 m/s^3) and whose lateral path moves 1 m right per second."""
    t = np.linspace(0.0, 5.0, 26)
    acceleration = np.minimum(2.0 * t, 2.0)
    speed = 20.0 + np.cumsum(np.r_[0.0, 0.5 * (acceleration[1:] + acceleration[:-1]) * 0.2])
    trajectory = PlannedTrajectory(t_s=t, s_m=20.0 * t, d_m=6.0 + t, speed_mps=speed,
                                   acceleration_mps2=acceleration)
    return Decision(action="keep", target_lane_id=2, trajectory=trajectory,
                    acceleration_mps2=0.2, target_d_m=6.1)


def test_a_meta_lane_change_waits_for_the_plan_s_lateral_move() -> None:
    """LANE_RIGHT steers at once: sent for a move that starts now, not for one that first
    passes a car for 2 s (the plan kept its lane then; sent early, it cut in beside it)."""
    class Vehicle:
        target_lane_index = ("0", "1", 1)
        target_speed = 25.0

    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=25.0, lane_id=2)
    meta = MetaDriver()
    now, later = lane_change_decision(0.0), lane_change_decision(2.0)
    assert lane_change_due(now, 0.0) and not lane_change_due(later, 0.0)
    assert not lane_change_due(later, 1.9) and lane_change_due(later, 2.0)
    assert meta.act(now, ego, Vehicle()) == 2  # LANE_RIGHT
    assert meta.act(later, ego, Vehicle()) == 1  # IDLE: keep the lane and the speed
    assert meta.act(later, ego, Vehicle(), age_s=2.0) == 2
    # a plan with no delay is due at once whatever its path: IDM/MOBIL's holds d on the
    # target lane's centre, an abort first carries on with the ego's lateral speed
    flat = replace(now, trajectory=replace(now.trajectory, d_m=np.full(26, 10.0)))
    assert meta.act(flat, ego, Vehicle()) == 2


def test_a_decision_s_lateral_delay_is_finite_and_not_negative() -> None:
    good = lane_change_decision(0.0)
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="lateral_delay_s must be finite and >= 0"):
            replace(good, lateral_delay_s=bad)


@pytest.mark.parametrize("bad", [0, 3, 4, 20, -5, 2.5, True])
def test_a_planner_rate_that_does_not_divide_the_loop_is_refused(bad: object) -> None:
    with pytest.raises(ValueError, match=r"planner_hz must be a whole divisor of the loop's "
                                         r"10 Hz \(one of \[10, 5, 2, 1\]\), got"):
        SimSettings(planner_hz=bad)  # type: ignore[arg-type]


def test_steps_per_plan() -> None:
    assert SimSettings().steps_per_plan == 1
    assert SimSettings(planner_hz=5).steps_per_plan == 2
    assert SimSettings(planner_hz=1).steps_per_plan == 10


def test_between_plans_the_driver_follows_the_plan_where_it_is_now() -> None:
    """At age 0 the decision's own command; later, the plan's acceleration one step past
    the age (the ramp goes on rather than the first command being held), and the
    lateral preview moves along the plan."""
    decision = _ramp_decision()
    assert planned_acceleration_at(decision, 0.3) == pytest.approx(0.6)
    driver = ContinuousDriver((-8.0, 6.0), dt_s=0.1)
    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=20.0, lane_id=2)
    fresh = driver.act(decision, ego)
    aged = driver.act(decision, ego, age_s=0.1)
    # [-1, 1] -> [-8, 6] m/s^2: a = 7 u - 1
    assert 7.0 * fresh[0] - 1.0 == pytest.approx(0.2)
    assert 7.0 * aged[0] - 1.0 == pytest.approx(0.4)
    # the plan is 0.1 m further right 0.1 s on: from the same state, steer harder right
    assert aged[1] > fresh[1] > 0.0


def test_the_meta_driver_reads_the_planned_speed_from_the_decision_s_age() -> None:
    class Vehicle:
        target_lane_index = ("0", "1", 1)
        target_speed = 20.0

    decision = _ramp_decision()
    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=20.0, lane_id=2)
    meta = MetaDriver(lookahead_s=1.0, speed_band_mps=2.5)
    # 1 s ahead the plan is 1 m/s faster (IDLE); 2.5 s ahead of a 1.5 s old plan, 4 m/s
    assert meta.act(decision, ego, Vehicle()) == 1
    assert meta.act(decision, ego, Vehicle(), age_s=1.5) == 3


@pytest.mark.parametrize("source", ["truth", "tracker"])
def test_advance_leaves_the_next_observation_as_if_every_step_was_observed(
        light: Scenario, source: str) -> None:
    world = HighwayWorld(light, SimSettings())
    settings = light.perception_settings().with_source(source)
    every, skipping = Perception(settings), Perception(settings)
    world.reset(5)
    every.reset(11)
    skipping.reset(11)
    action = np.zeros(2)
    for step in range(12):
        t = 0.1 * step
        seen = every.observe(world.road, world.ego_vehicle, t)
        if step % 3:
            skipping.advance(world.road, world.ego_vehicle, t)
            continue
        got = skipping.observe(world.road, world.ego_vehicle, t)
        assert [x.track_id for x in got] == [x.track_id for x in seen]
        for a, b in zip(got, seen, strict=True):
            np.testing.assert_array_equal(a.history, b.history)
            np.testing.assert_array_equal(a.covariance, b.covariance)
        world.step(action)
    assert len(seen) > 3


def test_a_5_hz_planner_is_called_every_other_step_on_10_hz_histories(
        light: Scenario) -> None:
    calls: list[Observation] = []
    result = run_episode(make_planner("mpc-cv"), light, 3, settings=SimSettings(planner_hz=5),
                         duration_s=3.0,
                         on_step=lambda world, observation, decision: calls.append(observation))
    assert result.steps == 30
    assert len(result.decision_ms) == len(calls) == 15
    assert [round(o.time_s, 6) for o in calls] == [round(0.2 * k, 6) for k in range(15)]
    late = calls[-1].tracks
    assert late and all(np.allclose(np.diff(tr.history[:, 0]), 0.1) for tr in late)
    assert len(result.applied_jerk_mps3) == 30  # every loop step is scored


def test_at_the_loop_s_rate_every_step_is_planned(light: Scenario) -> None:
    a = run_episode(make_planner("mpc-cv"), light, 3, duration_s=2.0)
    b = run_episode(make_planner("mpc-cv"), light, 3, settings=SimSettings(planner_hz=10),
                    duration_s=2.0)
    assert len(a.decision_ms) == a.steps == 20
    assert a.outcome() == b.outcome()


def test_the_planner_rate_reaches_the_run_and_its_summary(tmp_path: Path) -> None:
    import json

    from sims.cli import main

    out = tmp_path / "summary.json"
    csv = tmp_path / "episodes.csv"
    assert main(["evaluate", "--planner", "mpc-cv", "--episodes", "1", "--duration", "1.0",
                 "--planner-hz", "5", "--json", str(out), "--csv", str(csv)]) == 0
    summary = json.loads(out.read_text())
    assert summary["sim"]["planner_hz"] == 5 and summary["sim"]["decision_hz"] == 10
    assert summary["decision_ms"]["p50"] > 0.0


def test_an_evaluation_job_plans_at_its_settings_rate(light: Scenario) -> None:
    from sims.evaluate import EvaluationJob, evaluate

    job = EvaluationJob("mpc-cv", light, episodes=1, seed=2, duration_s=1.0,
                        settings=SimSettings(planner_hz=2))
    (result,) = evaluate(job)
    assert result.steps == 10 and len(result.decision_ms) == 2
