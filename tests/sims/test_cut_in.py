"""Cut-in drivers: who moves in front of the ego, when, and how a scenario asks for them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sims.cut_in import CutInSettings, make_cut_in_driver, wants_to_cut_in
from sims.env import HighwayWorld
from sims.scenarios import load_scenario

SETTINGS = CutInSettings(share=1.0, gap_range_m=(4.0, 10.0), min_closing_speed_mps=2.0)


@pytest.mark.parametrize(("driver_x", "driver_lane", "driver_speed", "expected"), [
    (112.0, 2, 20.0, True),    # 7 m ahead in the next lane, ego 5 m/s faster
    (112.0, 3, 20.0, False),   # two lanes away
    (112.0, 1, 20.0, False),   # in the ego's own lane already
    (120.0, 2, 20.0, False),   # 15 m ahead: too far
    (107.0, 2, 20.0, False),   # 2 m ahead: too close to decide
    (112.0, 2, 24.0, False),   # the ego closes in at 1 m/s only
    (95.0, 2, 20.0, False),    # behind the ego
])
def test_a_driver_cuts_in_only_ahead_of_a_closing_ego_in_the_next_lane(
        driver_x: float, driver_lane: int, driver_speed: float, expected: bool) -> None:
    assert wants_to_cut_in(driver_x, driver_lane, driver_speed, 5.0, 100.0, 1, 25.0, 5.0,
                           SETTINGS) is expected


def test_a_car_far_slower_than_the_ego_does_not_pull_out_in_front_of_it() -> None:
    capped = CutInSettings(share=1.0, gap_range_m=(4.0, 10.0), min_closing_speed_mps=2.0,
                           max_closing_speed_mps=6.0)
    assert wants_to_cut_in(112.0, 2, 20.0, 5.0, 100.0, 1, 25.0, 5.0, capped)
    assert not wants_to_cut_in(112.0, 2, 15.0, 5.0, 100.0, 1, 25.0, 5.0, capped)  # 10 m/s
    assert wants_to_cut_in(112.0, 2, 15.0, 5.0, 100.0, 1, 25.0, 5.0, SETTINGS)  # uncapped


def test_a_cut_in_driver_steers_into_the_ego_lane_once() -> None:
    world = HighwayWorld(load_scenario("nominal"))
    world.reset(0)
    ego, road = world.ego_vehicle, world.road
    lane = ego.lane_index
    next_lane = (lane[0], lane[1], lane[2] + 1 if lane[2] == 0 else lane[2] - 1)
    driver = next(v for v in road.vehicles if v is not ego and hasattr(v, "target_lane_index"))
    # park it 7 m (bumper to bumper) ahead of the ego in the next lane, 6 m/s slower
    road.vehicles = [ego, driver]
    driver.position = road.network.get_lane(next_lane).position(ego.position[0] + 12.0, 0.0)
    driver.lane_index = driver.target_lane_index = next_lane
    driver.heading, driver.speed = 0.0, ego.speed - 6.0
    make_cut_in_driver(driver, ego, SETTINGS)
    road.act()  # every driver decides (the ego, a bare Vehicle, holds its action)
    assert driver.target_lane_index == lane and driver.has_cut_in
    world.step(np.zeros(2))
    assert driver.velocity[1] * (lane[2] - next_lane[2]) > 0  # moving towards the ego's lane
    world.close()


def test_the_cut_in_scenario_turns_its_share_of_drivers() -> None:
    scenario = load_scenario("cut_in")
    settings = scenario.cut_in_settings()
    assert settings is not None
    world = HighwayWorld(scenario)
    world.reset(1)
    others = len(world.road.vehicles) - 1
    assert 0.25 * others < world.cut_in_drivers < 0.75 * others  # share 0.5, seeded draw
    world.close()
    assert load_scenario("nominal").cut_in_settings() is None


@pytest.mark.parametrize(("cut_in", "message"), [
    ("{share: 1.5}", "share must lie in"),
    ("{gap_range_m: [10, 4]}", "gap_range_m must be"),
    ("{gap_range_m: 5}", "gap_range_m must be"),
    ("{reckless: true}", "traffic.cut_in: unknown key"),
    ("{min_closing_speed_mps: 5, max_closing_speed_mps: 4}", "must exceed"),
])
def test_bad_cut_in_settings_are_named(tmp_path: Path, cut_in: str, message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(f"env_id: highway-v0\ntraffic: {{cut_in: {cut_in}}}\n")
    with pytest.raises(ValueError, match=message):
        load_scenario(str(path))


def test_cut_in_cannot_join_native_traffic_or_the_recorder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    path = tmp_path / "native.yaml"
    path.write_text("env_id: highway-v0\ntraffic: {native: true, cut_in: {share: 0.5}}\n")
    with pytest.raises(ValueError, match="cannot be combined.*cut_in"):
        load_scenario(str(path))
    out = tmp_path / "rec.csv"
    assert main(["data", "simulate", "--out", str(out), "--minutes", "0.1",
                 "--scenario", "cut_in"]) == 2
    assert "traffic.cut_in" in capsys.readouterr().err
    assert not out.exists()
