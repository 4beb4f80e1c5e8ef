from __future__ import annotations

import pytest

from planner import HybridPlanner, PlannerSettings
from planner.settings import DEFAULT_CONFIG_PATH


def test_default_yaml_matches_the_dataclass_defaults():
    assert PlannerSettings.from_yaml(DEFAULT_CONFIG_PATH) == PlannerSettings()


def test_unknown_key_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"planner\.mpc: unknown key\(s\) \['horizon'\]"):
        PlannerSettings.from_dict({"mpc": {"horizon": 30}})
    with pytest.raises(ValueError, match="unknown key.*'mcp'"):
        PlannerSettings.from_dict({"mcp": {}})


def test_wrong_type_is_an_error():
    with pytest.raises(ValueError, match="horizon_steps: expected int"):
        PlannerSettings.from_dict({"mpc": {"horizon_steps": 2.5}})


def test_the_intent_model_precision_is_a_known_name():
    assert PlannerSettings().intent.model_precision == "int8"  # the default
    assert PlannerSettings.from_dict(
        {"intent": {"model_precision": "float32"}}).intent.model_precision == "float32"
    with pytest.raises(ValueError, match="intent.model_precision: expected one of float32, "
                                         "int8, got 'fp16'"):
        PlannerSettings.from_dict({"intent": {"model_precision": "fp16"}})
    with pytest.raises(ValueError, match="model_precision: expected str, got 8"):
        PlannerSettings.from_dict({"intent": {"model_precision": 8}})


def test_short_horizon_is_rejected():
    with pytest.raises(ValueError, match="shorter than the 4 s"):
        PlannerSettings.from_dict({"mpc": {"horizon_steps": 10}})


def test_lane_change_heading_outside_zero_to_right_angle_is_rejected():
    with pytest.raises(ValueError, match="max_lane_change_heading_rad must lie in"):
        PlannerSettings.from_dict({"motion": {"max_lane_change_heading_rad": 1.6}})


def test_yaml_error_names_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("chance:\n  risk: 0.1\n")
    with pytest.raises(ValueError, match="bad.yaml.*'risk'"):
        PlannerSettings.from_yaml(path)


def test_settings_change_the_planner():
    settings = PlannerSettings.from_dict({"mpc": {"horizon_steps": 30}})
    planner = HybridPlanner(settings)
    assert planner.settings.mpc.horizon_steps == 30
