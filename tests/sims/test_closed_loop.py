"""Closed-loop evaluation: short seeded highway-env episodes end to end."""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.base import Planner
from planner.messages import Decision, EgoState, Observation
from sims.baselines import IdmMobilPlanner, constant_acceleration_plan, make_planner
from sims.drive import ContinuousDriver, LateralControllerSettings, steering_angle
from sims.episode import EpisodeResult, ego_at_fault, min_ttc, run_episode
from sims.evaluate import EvaluationJob, episode_seeds, evaluate
from sims.report import (
    comparison_table,
    paired_speed_gain,
    summarize,
    wilson_interval,
    write_csv,
)
from sims.scenarios import Scenario, load_scenario

SHORT_S = 4.0  # [s] episodes long enough for traffic to interact, short enough for CI


@pytest.fixture(scope="module")
def light() -> Scenario:
    """Nominal 4-lane traffic with fewer vehicles: a quick scene."""
    nominal = load_scenario("nominal")
    return replace(nominal, name="light",
                   env_config={**nominal.env_config, "vehicles_count": 15})


class FullThrottle(Planner):
    """Floors it in its lane: must end up in the car ahead."""

    name = "full-throttle"

    def _plan(self, observation: Observation) -> Decision:
        ego = observation.ego
        centre = float(observation.lanes.lane_center_m(ego.lane_id))
        return Decision(action="keep", target_lane_id=ego.lane_id,
                        trajectory=constant_acceleration_plan(ego.s_m, ego.speed_mps, 6.0,
                                                              centre),
                        acceleration_mps2=6.0, target_d_m=centre)


class BangBang(Planner):
    """Alternates +-1.5 m/s^2 every decision: an applied jerk of 3 / 0.1 = 30 m/s^3."""

    name = "bang-bang"

    def _plan(self, observation: Observation) -> Decision:
        ego = observation.ego
        centre = float(observation.lanes.lane_center_m(ego.lane_id))
        a = 1.5 if round(observation.time_s * 10) % 2 == 0 else -1.5
        return Decision(action="keep", target_lane_id=ego.lane_id,
                        trajectory=constant_acceleration_plan(ego.s_m, ego.speed_mps, a,
                                                              centre),
                        acceleration_mps2=a, target_d_m=centre)


def test_jerk_p99_is_the_applied_jerk(light: Scenario) -> None:
    """The applied acceleration flips by 3 m/s^2 every 0.1 s: |jerk| 30 m/s^3 at every
    step but the first (from the initial acceleration). The summary pools the steps."""
    result = run_episode(BangBang(), light, seed=2, duration_s=2.0)
    assert len(result.applied_jerk_mps3) == result.steps
    assert np.abs(result.applied_jerk_mps3[1:]) == pytest.approx(30.0)
    assert result.jerk_p99_mps3 == pytest.approx(30.0, rel=0.02)
    smooth = run_episode(IdmMobilPlanner(enable_lane_change=False), light, seed=2,
                         duration_s=2.0)
    summary = summarize([result, smooth])
    pooled = np.abs(np.concatenate([result.applied_jerk_mps3, smooth.applied_jerk_mps3]))
    assert summary["jerk_p99_mps3"] == pytest.approx(float(np.percentile(pooled, 99)))


@pytest.mark.parametrize("planner", ["idm-mobil", "hybrid"])
def test_short_episode_runs_end_to_end(light: Scenario, planner: str) -> None:
    result = run_episode(make_planner(planner), light, seed=3, duration_s=SHORT_S)
    assert result.steps == 40
    assert not result.collided
    assert 15.0 < result.mean_speed_mps < 35.0
    assert result.distance_m == pytest.approx(result.mean_speed_mps * SHORT_S, rel=0.1)
    assert len(result.decision_ms) == result.steps
    assert result.min_ttc_s > 0.0


def test_same_seed_same_episode_other_seed_other_traffic(light: Scenario) -> None:
    first = run_episode(make_planner("idm-mobil"), light, seed=11, duration_s=SHORT_S)
    again = run_episode(make_planner("idm-mobil"), light, seed=11, duration_s=SHORT_S)
    other = run_episode(make_planner("idm-mobil"), light, seed=12, duration_s=SHORT_S)
    assert first.outcome() == again.outcome()
    assert first.outcome() != other.outcome()


def test_a_crash_is_detected_counted_and_blamed_on_the_ego(light: Scenario) -> None:
    dense = replace(light, env_config={**light.env_config, "vehicles_density": 3.0,
                                       "vehicles_count": 20})
    results = [run_episode(FullThrottle(), dense, seed=s, duration_s=15.0) for s in range(2)]
    assert all(r.collided for r in results)
    assert all(r.ego_at_fault for r in results)  # it ran into the car ahead
    assert all(r.crash_time_s <= 15.0 and r.steps < 150 for r in results)
    summary = summarize(results)
    assert summary["collisions"] == 2
    assert summary["collision_rate"] == 1.0
    assert summary["ego_at_fault_collisions"] == 2
    lo, hi = summary["collision_rate_ci95"]
    assert lo < 1.0 == hi


def test_one_and_two_workers_give_the_same_results(light: Scenario) -> None:
    job = EvaluationJob("idm-mobil", light, episodes=3, seed=5, duration_s=3.0)
    one = evaluate(job, workers=1)
    two = evaluate(job, workers=2)
    assert [r.outcome() for r in one] == [r.outcome() for r in two]
    assert [r.seed for r in one] == episode_seeds(5, 3)


def test_episode_seeds_do_not_depend_on_the_run_length() -> None:
    assert episode_seeds(0, 5)[:3] == episode_seeds(0, 3)
    assert len(set(episode_seeds(0, 100))) == 100


def test_ray_backend_without_ray_is_a_clear_error(light: Scenario,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, installed or not
    job = EvaluationJob("idm-keep", light, episodes=1, seed=0, duration_s=1.0)
    with pytest.raises(ValueError, match="pip install"):
        evaluate(job, backend="ray")


# -- scoring ---------------------------------------------------------------------
@pytest.mark.parametrize(("k", "n", "expected"), [
    (0, 300, (0.0, 0.01264)),  # the "no collision in 300 episodes" bound
    (0, 10, (0.0, 0.27753)),
    (5, 10, (0.23659, 0.76341)),
    (10, 10, (0.72247, 1.0)),
    (1, 100, (0.00177, 0.05449)),
])
def test_wilson_interval_matches_known_values(k: int, n: int,
                                              expected: tuple[float, float]) -> None:
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(expected[0], abs=1e-5)
    assert hi == pytest.approx(expected[1], abs=1e-5)


def test_wilson_interval_is_exactly_0_or_1_at_the_ends() -> None:
    assert wilson_interval(0, 300)[0] == 0.0  # not 8.7e-19
    assert wilson_interval(7, 7)[1] == 1.0


def test_wilson_interval_rejects_impossible_counts() -> None:
    with pytest.raises(ValueError, match="trials"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(4, 3)


def _episode(planner: str, seed: int, speed: float, duration: float = 40.0) -> EpisodeResult:
    return EpisodeResult(planner, "nominal", seed, seed, False, False, math.nan, 400, duration,
                         speed, speed * duration, 0, 5.0, 1.0, 1.0, 2.0, 0, 1.0)


def test_paired_speed_gain_pairs_episodes_by_seed() -> None:
    reference = [_episode("idm-mobil", k, 20.0 + k) for k in range(8)]
    # 10 % faster than the reference on every seed, handed in shuffled
    faster = [_episode("hybrid", k, 1.1 * (20.0 + k)) for k in (3, 0, 7, 1, 5, 2, 6, 4)]
    gain = paired_speed_gain(faster, reference)
    assert gain["gain"] == pytest.approx(0.10)
    assert gain["ci95"] == pytest.approx([0.10, 0.10])  # pairing removes the seeds' spread
    assert gain["reference"] == "idm-mobil" and gain["episodes"] == 8
    # faster on some seeds, slower on others: the interval straddles 0 and is seeded
    mixed = [_episode("hybrid", k, (20.0 + k) * (1.3 if k % 2 else 0.8)) for k in range(8)]
    first, again = paired_speed_gain(mixed, reference), paired_speed_gain(mixed, reference)
    assert first == again
    assert first["ci95"][0] < 0.0 < first["ci95"][1]
    with pytest.raises(ValueError, match="no episode seeds in common"):
        paired_speed_gain(faster, [_episode("idm-mobil", 99, 20.0)])


def test_fault_rule() -> None:
    ego, v = np.array([100.0, 4.0]), np.array([30.0, 0.0])
    assert ego_at_fault(ego, v, np.array([104.0, 4.0]), np.array([20.0, 0.0]))  # rear-ends
    assert not ego_at_fault(ego, v, np.array([96.0, 4.0]), np.array([35.0, 0.0]))  # hit from behind
    assert ego_at_fault(ego, np.array([30.0, 1.5]), np.array([97.0, 6.0]),
                        np.array([30.0, 0.0]))  # cuts in on a vehicle alongside


def test_min_ttc_counts_only_closing_vehicles_ahead_in_the_ego_path() -> None:
    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=30.0, lane_id=2)
    states = np.array([[25.0, 6.0, 20.0, 0.0],  # ahead, same lane, 10 m/s slower: 20 m / 10
                       [15.0, 10.0, 10.0, 0.0],  # next lane
                       [-20.0, 6.0, 40.0, 0.0]])  # behind
    assert min_ttc(ego, states, np.full(3, 5.0), np.full(3, 2.0)) == pytest.approx(2.0)


def test_csv_and_table(tmp_path: Path, light: Scenario) -> None:
    results = [run_episode(IdmMobilPlanner(enable_lane_change=False), light, seed=1,
                           duration_s=1.0)]
    path = write_csv(results, tmp_path / "episodes.csv")
    header, row = path.read_text().splitlines()
    assert header.startswith("planner,scenario,episode,seed,collided")
    assert row.startswith("idm-keep,light,0,1,False")
    assert header.endswith(",wall_s,jerk_p99_mps3,best_efforts")  # new columns go at the end
    table = comparison_table([summarize(results)])
    assert "idm-keep" in table and "jerk p99" in table


# -- driving ---------------------------------------------------------------------
def test_steering_turns_towards_the_target_and_straightens_on_it() -> None:
    settings = LateralControllerSettings()
    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=25.0, lane_id=2)
    assert steering_angle(ego, 10.0, settings) > 0.0  # target to the right (d grows right)
    assert steering_angle(ego, 2.0, settings) < 0.0
    assert steering_angle(ego, 6.0, settings) == pytest.approx(0.0)


def test_acceleration_maps_onto_the_action_range() -> None:
    driver = ContinuousDriver((-8.0, 6.0))
    ego = EgoState(s_m=0.0, d_m=6.0, speed_mps=25.0, lane_id=2)
    plan = constant_acceleration_plan(0.0, 25.0, -8.0, 6.0)
    brake = Decision("keep", 2, plan, -8.0, 6.0)
    assert driver.act(brake, ego)[0] == pytest.approx(-1.0)
    coast = Decision("keep", 2, plan, -1.0, 6.0)
    assert driver.act(coast, ego)[0] == pytest.approx(0.0)
    assert math.isclose(driver.act(coast, ego)[1], 0.0, abs_tol=1e-9)


def test_merge_scenario_runs_with_continuous_actions() -> None:
    merge = load_scenario("merge")
    result = run_episode(make_planner("idm-keep"), merge, seed=0, duration_s=2.0)
    assert result.steps == 20
    assert result.mean_speed_mps > 20.0


def test_no_vehicle_starts_inside_the_ego_at_high_density() -> None:
    from sims.env import MIN_START_GAP_M, HighwayWorld

    world = HighwayWorld(load_scenario("very_dense"))
    for seed in (909238498, 1227430691):
        world.reset(seed)
        ego = world.ego_vehicle
        for v in world.road.vehicles:
            if v is not ego and abs(v.position[1] - ego.position[1]) < 2.0:
                assert abs(v.position[0] - ego.position[0]) - 5.0 >= MIN_START_GAP_M
    world.close()


def test_planner_config_reaches_the_mpc_planners_and_a_bad_one_is_refused(
        light: Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner.settings import PlannerSettings
    from sims.cli import main

    slow = PlannerSettings.from_dict({"mpc": {"desired_speed_mps": 12.0}})
    job = EvaluationJob("mpc-cv", light, episodes=1, seed=3, duration_s=3.0,
                        planner_settings=slow)
    default = EvaluationJob("mpc-cv", light, episodes=1, seed=3, duration_s=3.0)
    assert evaluate(job)[0].mean_speed_mps < evaluate(default)[0].mean_speed_mps - 1.0

    config = tmp_path / "planner.yaml"
    config.write_text("mpc:\n  desired_sped_mps: 12.0\n")
    status = main(["evaluate", "--planner", "mpc-cv", "--episodes", "1", "--duration", "1",
                   "--planner-config", str(config)])
    assert status == 2
    assert "desired_sped_mps" in capsys.readouterr().err


def test_the_summary_records_the_seed_the_planner_settings_and_the_run_options(
        tmp_path: Path) -> None:
    import json

    from sims.cli import main

    config = tmp_path / "planner.yaml"
    config.write_text("mpc:\n  desired_speed_mps: 25.0\n")
    for planner, expected in (("mpc-cv", str(config.resolve())), ("idm-mobil", None)):
        out = tmp_path / f"{planner}.json"
        assert main(["evaluate", "--planner", planner, "--episodes", "1", "--duration", "0.5",
                     "--seed", "7", "--planner-config", str(config), "--json", str(out)]) == 0
        summary = json.loads(out.read_text())
        assert summary["seed"] == 7
        assert summary["planner_config"] == expected  # the IDM planners ignore it
        if expected is None:
            assert summary["planner_settings"] is None
        else:
            assert summary["planner_settings"]["mpc"]["desired_speed_mps"] == 25.0
        assert summary["duration_s"] == 0.5 and summary["sim"]["action"] == "continuous"
        assert summary["scenario_definition"]["name"] == "nominal"


def test_other_drivers_judge_cutting_in_front_of_the_ego_like_any_follower(
        light: Scenario) -> None:
    from sims.env import HighwayWorld, SimSettings

    world = HighwayWorld(light, SimSettings())
    world.reset(0)
    ego = world.ego_vehicle
    assert ego.target_speed == SimSettings().ego_target_speed_mps
    # MOBIL's safety test: the braking a lane change would impose on its new follower.
    # Without a target speed, highway-env's IDM predicted ~1e14 m/s^2 for the ego, so no
    # one ever changed lanes in front of it.
    other = next(v for v in world.road.vehicles if v is not ego)
    other.position = ego.position + np.array([40.0, 0.0])
    other.speed = ego.speed
    assert -5.0 < other.acceleration(ego_vehicle=ego, front_vehicle=other) < 3.0


def test_compare_writes_the_table_chart_and_paired_speed_gains(tmp_path: Path,
                                                               capsys: Any) -> None:
    import json

    from sims.cli import main

    out = tmp_path / "cmp"
    assert main(["compare", "--planners", "idm-keep,idm-mobil", "--episodes", "2",
                 "--duration", "1", "--seed", "4", "--out", str(out)]) == 0
    summaries = json.loads((out / "summary.json").read_text())
    by_planner = {s["planner"]: s for s in summaries}
    assert by_planner["idm-mobil"]["speed_vs_reference"] is None  # the reference itself
    gain = by_planner["idm-keep"]["speed_vs_reference"]
    assert gain["reference"] == "idm-mobil" and gain["episodes"] == 2
    assert gain["ci95"][0] <= gain["gain"] <= gain["ci95"][1]
    assert (out / "compare.png").stat().st_size > 0
    assert "idm-keep vs idm-mobil on nominal" in capsys.readouterr().out


def test_compare_planner_list_drops_repeats_and_refuses_none() -> None:
    from sims.cli import CommandError
    from sims.commands.evaluate import planner_list

    assert planner_list("hybrid, idm-mobil,hybrid") == ["hybrid", "idm-mobil"]
    with pytest.raises(CommandError, match="no planner"):
        planner_list(" , ")


def test_paired_speed_gain_refuses_a_reference_that_never_moved() -> None:
    with pytest.raises(ValueError, match="positive distance"):
        paired_speed_gain([_episode("hybrid", 0, 20.0)], [_episode("idm-mobil", 0, 0.0)])
