"""Scenario files: the suite loads; every section rejects unknown keys by name."""

from __future__ import annotations

from pathlib import Path

import pytest

from sims.scenarios import available_scenarios, load_scenario

SUITE = ("nominal", "dense", "very_dense", "aggressive", "noisy_sensing", "merge")


def test_the_suite_loads_by_name() -> None:
    assert set(SUITE) <= set(available_scenarios())
    very_dense = load_scenario("very_dense")
    assert very_dense.env_config["lanes_count"] == 5
    assert very_dense.env_config["vehicles_density"] == 3.0
    assert load_scenario("noisy_sensing").perception_settings().source == "tracker"
    assert load_scenario("merge").env_id.startswith("merge")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "custom.yaml"
    path.write_text(text)
    return path


def test_a_path_to_any_yaml_in_the_schema_loads(tmp_path: Path) -> None:
    path = _write(tmp_path, "env_id: highway-v0\nenv_config: {lanes_count: 3}\n"
                  "sensing: {source: tracker, s_std_m: 2.0}\n")
    scenario = load_scenario(str(path))
    assert scenario.name == "custom"
    perception = scenario.perception_settings()
    assert perception.sensing.s_std_m == 2.0
    assert perception.tracker.s_std_m == 2.0  # the tracker assumes the sensor's noise


@pytest.mark.parametrize(("text", "message"), [
    ("env_id: highway-v0\nlanes: 4\n", "unknown scenario key.*lanes"),
    ("env_id: highway-v0\nenv_config: {lane_count: 4}\n", "unknown env_config key.*lane_count"),
    ("env_id: highway-v9\n", "unknown env_id 'highway-v9'"),
    ("traffic: {driver_mix: {reckless: 1.0}}\n", "reckless"),
    ("sensing: {s_noise: 1.0}\n", "unknown sensing setting.*s_noise"),
    ("sensing: {source: lidar}\n", "source must be one of"),
    ("sensing: {tracker: {gate: 3}}\n", "gate"),
    ("env_config: [1, 2]\n", "env_config must be a mapping"),
    ("env_id: highway-v0\n  bad: [\n", "not valid YAML"),
])
def test_bad_scenarios_are_errors_naming_the_culprit(tmp_path: Path, text: str,
                                                      message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_scenario(str(_write(tmp_path, text)))


def test_unknown_scenario_name_lists_the_available_ones() -> None:
    with pytest.raises(ValueError, match="unknown scenario 'nominl'.*nominal"):
        load_scenario("nominl")


def test_missing_scenario_file() -> None:
    with pytest.raises(FileNotFoundError):
        load_scenario("/nonexistent/scenario.yaml")
