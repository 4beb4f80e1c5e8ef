from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from sims.cli import main


def test_stats_json_on_the_real_ngsim_rows(peachtree_csv: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.warns(UserWarning):
        assert main(["data", "stats", "--data", str(peachtree_csv), "--json",
                     "--history", "6"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["vehicles"] == 223
    assert set(stats) == {"vehicles", "frames", "lane_changes", "segments"}
    assert set(stats["lane_changes"]) == {"left", "right"}
    assert set(stats["segments"]) == {"left", "keep", "right"}
    assert sum(stats["segments"].values()) > 0


def test_simulate_then_stats(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "small.yaml"
    scenario.write_text("env_config: {lanes_count: 2}\ntraffic: {road_length_m: 200.0}\n")
    out = tmp_path / "sim.csv"
    assert main(["data", "simulate", "--out", str(out), "--minutes", "0.1", "--seed", "1",
                 "--scenario", str(scenario)]) == 0
    assert main(["data", "stats", "--data", str(out), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["frames"] == 60 and stats["vehicles"] > 5


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("env_confg: {}\n", r"unknown scenario key\(s\) \['env_confg'\]"),
        ("traffic: {driver_mx: {}}\n", r"traffic: unknown key\(s\) \['driver_mx'\]"),
        ("traffic: [1, 2\n", "not valid YAML"),
    ],
)
def test_bad_scenarios_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 yaml_text: str, message: str) -> None:
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml_text)
    out = tmp_path / "never.csv"
    code = main(["data", "simulate", "--out", str(out), "--minutes", "0.1",
                 "--scenario", str(scenario)])
    assert code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def test_unknown_scenario_name(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["data", "simulate", "--out", str(tmp_path / "x.csv"), "--minutes", "1",
                 "--scenario", "moon"]) == 2
    assert "unknown scenario 'moon'" in capsys.readouterr().err
