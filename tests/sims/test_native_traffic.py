"""Native traffic: highway-env's own vehicles, untouched; the peers' settings; the cut-in
scenario's drivers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sims.env import HighwayWorld
from sims.report import summarize
from sims.scenarios import available_scenarios, load_scenario

PEERS = ("peers/dilu_4lanes_density2", "peers/dilu_5lanes_density2_5",
         "peers/dilu_5lanes_density3", "peers/highway_fast", "peers/merge")
IDM_PARAMETERS = ("target_speed", "DELTA", "TIME_WANTED", "DISTANCE_WANTED", "POLITENESS",
                  "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED",
                  "LANE_CHANGE_DELAY", "COMFORT_ACC_MAX", "TAU_LATERAL", "LENGTH")


def _vehicles(road: Any, ego: Any) -> list[tuple[Any, ...]]:
    """Every other vehicle's state and IDM/MOBIL parameters, in road order."""
    return [(tuple(np.round(v.position, 9)), round(float(v.speed), 9), type(v).__name__,
             *(getattr(v, name, None) for name in IDM_PARAMETERS))
            for v in road.vehicles if v is not ego]


@pytest.mark.parametrize("name", ["peers/dilu_5lanes_density3", "peers/merge"])
def test_native_traffic_is_exactly_what_highway_env_makes(name: str) -> None:
    import gymnasium as gym
    import highway_env  # noqa: F401

    scenario = load_scenario(name)
    world = HighwayWorld(scenario)
    plain = gym.make(scenario.env_id, config={**scenario.env_config,
                                              "simulation_frequency": 10,
                                              "policy_frequency": 10})
    for seed in (0, 7):
        world.reset(seed)
        plain.reset(seed=seed)
        base: Any = plain.unwrapped
        assert world.removed_at_start == 0 and world.styles == {}
        assert _vehicles(world.road, world.ego_vehicle) == _vehicles(base.road, base.vehicle)
        np.testing.assert_allclose(world.ego_vehicle.position, base.vehicle.position)
        assert world.ego_vehicle.speed == pytest.approx(base.vehicle.speed)
    world.close()
    plain.close()


def test_re_parameterised_traffic_is_not_native() -> None:
    """The contrast: the suite's scenarios do change highway-env's drivers."""
    world = HighwayWorld(load_scenario("nominal"))
    world.reset(0)
    politeness = {round(float(getattr(v, "POLITENESS", 0.0)), 6) for v in world.road.vehicles
                  if v is not world.ego_vehicle}
    assert len(politeness) > 2  # highway-env gives every driver the same
    world.close()


@pytest.mark.parametrize(("traffic", "message"), [
    ("{native: true, driver_mix: {idm: 1.0}}", "cannot be combined.*driver_mix"),
    ("{native: yes please}", "traffic.native must be true or false"),
    ("{native: 1}", "traffic.native must be true or false"),
])
def test_native_with_other_traffic_keys_is_refused(tmp_path: Path, traffic: str,
                                                    message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(f"env_id: highway-v0\ntraffic: {traffic}\n")
    with pytest.raises(ValueError, match=message):
        load_scenario(str(path))


def test_native_false_is_ordinary_traffic(tmp_path: Path) -> None:
    path = tmp_path / "ordinary.yaml"
    path.write_text("env_id: highway-v0\ntraffic: {native: false, driver_mix: {idm: 1.0}}\n")
    scenario = load_scenario(str(path))
    assert not scenario.native_traffic
    assert scenario.recorder_settings().driver_mix == {"idm": 1.0}


def test_the_recorder_refuses_native_traffic() -> None:
    with pytest.raises(ValueError, match="native highway-env traffic"):
        load_scenario("peers/highway_fast").recorder_settings()


def test_the_peer_settings_are_shipped_as_published() -> None:
    assert set(PEERS) <= set(available_scenarios())
    for name in PEERS:
        assert load_scenario(name).native_traffic
    dilu = {name: load_scenario(f"peers/{name}").env_config for name in
            ("dilu_4lanes_density2", "dilu_5lanes_density2_5", "dilu_5lanes_density3")}
    assert [(c["lanes_count"], c["vehicles_density"]) for c in dilu.values()] == [
        (4, 2.0), (5, 2.5), (5, 3.0)]
    for config in dilu.values():
        assert (config["vehicles_count"], config["ego_spacing"], config["duration"]) == (
            50, 4, 20)
    assert load_scenario("peers/highway_fast").env_config == {}
    assert load_scenario("peers/merge").env_id == "merge-v0"


def test_merge_v0_has_its_two_lanes() -> None:
    world = HighwayWorld(load_scenario("peers/merge"))
    assert world.lanes.lane_count == 2
    world.close()


def test_style_parameters_reach_the_drivers_and_bad_ones_are_named(tmp_path: Path) -> None:
    path = tmp_path / "reckless.yaml"
    path.write_text("env_id: highway-v0\nenv_config: {vehicles_count: 20}\ntraffic:\n"
                    "  driver_mix: {idm: 0.5, aggressive: 0.5}\n"
                    "  lane_change_time_range_s: [0.25, 0.45]\n"
                    "  style_parameters: {aggressive: {LANE_CHANGE_MAX_BRAKING_IMPOSED: 9.0}}\n")
    world = HighwayWorld(load_scenario(str(path)))
    world.reset(3)
    aggressive = [world.road.vehicles[i] for i, s in world.styles.items() if s == "aggressive"]
    assert aggressive
    assert {v.LANE_CHANGE_MAX_BRAKING_IMPOSED for v in aggressive} == {9.0}
    assert all(0.25 <= v.TAU_LATERAL <= 0.45 for v in aggressive)
    idm = [world.road.vehicles[i] for i, s in world.styles.items() if s == "idm"]
    assert idm and all(v.LANE_CHANGE_MAX_BRAKING_IMPOSED != 9.0 for v in idm)
    world.close()
    for traffic, message in [
        ("{style_parameters: {reckless: {POLITENESS: 0}}}", "unknown driver style 'reckless'"),
        ("{style_parameters: {idm: {POLITNESS: 0}}}", "unknown parameter.*POLITNESS"),
        ("{style_parameters: {idm: {POLITENESS: fast}}}", "POLITENESS must be a finite"),
    ]:
        path = tmp_path / "bad.yaml"
        path.write_text(f"env_id: highway-v0\ntraffic: {traffic}\n")
        with pytest.raises(ValueError, match=message):
            load_scenario(str(path))


def test_summary_has_the_success_rate_with_its_interval() -> None:
    from sims.episode import EpisodeResult

    def result(k: int, collided: bool) -> EpisodeResult:
        return EpisodeResult("p", "s", k, k, collided, collided, 1.0, 10, 1.0, 20.0, 20.0, 0,
                             9.0, 0.1, 1.0, 1.0, 0, 0.1)

    summary = summarize([result(k, k < 3) for k in range(10)])
    assert summary["success_rate"] == pytest.approx(0.7)
    lo, hi = summary["success_rate_ci95"]
    c_lo, c_hi = summary["collision_rate_ci95"]
    assert (lo, hi) == pytest.approx((1 - c_hi, 1 - c_lo))
    assert lo < 0.7 < hi


def test_a_start_behind_a_slower_car_0_7_m_ahead_is_lost_even_at_full_braking() -> None:
    """DiLu's density-3 spawn: seed 673228719 puts a car 0.7 m ahead of the ego, 3.8 m/s
    slower; braking at 8 m/s^2 from the first step cannot stop the gap from closing,
    while a seed with a clear start survives the same braking."""
    from benchmarks.native_reference import full_braking_episode

    config = load_scenario("peers/dilu_5lanes_density3").env_config
    crashed, _ = full_braking_episode("highway-v0", config, 673228719, horizon_s=2.0)
    assert crashed
    clear, _ = full_braking_episode("highway-v0", config, 33950613, horizon_s=2.0)
    assert not clear


def test_highway_envs_own_idm_ego_runs_a_short_native_episode() -> None:
    from benchmarks.native_reference import native_idm_episode

    crashed, speed = native_idm_episode("highway-v0", {"lanes_count": 3, "vehicles_count": 10,
                                                       "duration": 3}, seed=1)
    assert not crashed and 15.0 < speed < 35.0


def test_the_oracle_knows_a_ramp_car_merges() -> None:
    """merge-v0 numbers its ramp lane on its own, so the ramp car's target lane equals its
    lane there; its true intent is still the move onto the road (without that the oracle
    planner ignored it and ran into 22 of 100 merges)."""
    from sims.perception import Perception, PerceptionSettings

    world = HighwayWorld(load_scenario("peers/merge"))
    world.reset(0)
    perception = Perception(PerceptionSettings(), world.lane_width_m)
    perception.reset(0)
    tracks = perception.observe(world.road, world.ego_vehicle, 0.0)
    intents = perception.true_intents(world.road, tracks, world.styles, world.lanes)
    ramp = [t for t in tracks if t.d > world.lanes.boundaries_m[-1]]
    assert ramp
    for track in ramp:
        assert tuple(intents[track.track_id].probabilities) == (1.0, 0.0, 0.0)
    on_road = [t for t in tracks if t.d <= world.lanes.boundaries_m[-1]]
    assert all(intents[t.track_id].probabilities[0] < 1.0 for t in on_road)
    world.close()
