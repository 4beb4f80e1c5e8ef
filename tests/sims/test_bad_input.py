"""Bad-input corpus of the CLI: every case exits with its code (2 bad input, 1 failure
during the work, 130 Ctrl-C) and one line on stderr naming the culprit."""

from __future__ import annotations

import json
import math
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sims.evaluate
from tests.cli_helpers import assert_fails, run_cli

EVALUATE = ["evaluate", "--planner", "idm-keep", "--scenario", "nominal", "--episodes", "1",
            "--duration", "0.5"]


# -- 1. the CLI contract ---------------------------------------------------------------
@pytest.mark.parametrize(("argv", "patterns"), [
    (["fly"], (r"invalid choice: 'fly'",)),
    (["evaluate"], (r"the following arguments are required: --planner",)),
    (["evaluate", "--planner", "hybrid", "--episodes", "ten"],
     (r"--episodes: invalid int value: 'ten'",)),
    ([*EVALUATE, "--workers", "0"], (r"--workers", r"got 0")),
    (["evaluate", "--planner", "hybrid", "--episodes", "0"], (r"--episodes", r"got 0")),
    ([*EVALUATE, "--duration", "-5"], (r"--duration", r"-5")),
    ([*EVALUATE, "--duration", "nan"], (r"--duration", r"nan")),
    ([*EVALUATE, "--planner-hz", "3"], (r"--planner-hz", r"divisor of the loop's 10 Hz",
                                        r"\[10, 5, 2, 1\]", r"got 3")),
    ([*EVALUATE, "--planner-hz", "0"], (r"--planner-hz", r"got 0")),
    ([*EVALUATE, "--planner-hz", "20"], (r"--planner-hz", r"got 20")),
    ([*EVALUATE, "--planner-hz", "2.5"], (r"--planner-hz: invalid int value: '2\.5'",)),
    (["evaluate", "--planner", "hybird"], (r"unknown planner 'hybird'", r"idm-mobil")),
    (["data", "simulate", "--out", "x.csv", "--minutes", "0"], (r"--minutes", r"got 0")),
    (["data", "stats", "--data", "x.csv", "--history", "0"], (r"--history", r"got 0")),
    (["bench", "planner", "--episodes", "-2"], (r"--episodes: expected a finite number >= 0",)),
    (["bench", "data", "--rows", "-5"], (r"--rows", r"got -5")),
    (["bench", "risk", "--samples", "10"], (r"--samples must be >= 100", r"got 10")),
    (["bench", "intent-cost", "--episodes", "0"], (r"--episodes must be >= 1", r"got 0")),
    (["bench", "intent-cost", "--scenario", "nosuch"], (r"unknown scenario 'nosuch'",)),
    ([*EVALUATE, "--seed", "-1"], (r"argument --seed: expected a whole number >= 0, got -1",)),
    (["data", "simulate", "--out", "x.csv", "--minutes", "1", "--seed", "1.5"],
     (r"argument --seed: expected a whole number >= 0, got '1\.5'",)),
    (["train", "--model", "ffnn", "--data", "x.csv", "--history", "6", "--out", "m",
      "--seed", "-3"], (r"argument --seed", r"got -3")),
])
def test_bad_flags_are_one_line_and_exit_2(argv: list[str], patterns: tuple[str, ...],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert_fails(argv, capsys, 2, *patterns)


def test_help_still_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    assert main(["--help"]) == 0
    assert "COMMAND" in capsys.readouterr().out


def _failing_evaluate(error: BaseException) -> Any:
    def evaluate(*args: Any, **kwargs: Any) -> Any:
        raise error

    return evaluate


def test_a_failure_during_the_run_exits_1_without_a_traceback(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    monkeypatch.delenv("LANECHANGE_DEBUG", raising=False)
    monkeypatch.setattr(sims.evaluate, "evaluate", _failing_evaluate(RuntimeError("boom")))
    assert_fails([*EVALUATE, "--json", str(tmp_path / "s.json")], capsys, 1,
                 r"error during the run: RuntimeError: boom", r"LANECHANGE_DEBUG=1")
    assert not (tmp_path / "s.json").exists()
    # a ValueError raised once the work has begun is the work's failure, not the input's
    monkeypatch.setattr(sims.evaluate, "evaluate", _failing_evaluate(ValueError("bad step")))
    assert_fails(EVALUATE, capsys, 1, r"error during the run: bad step")


def test_debug_env_prints_the_traceback(monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    monkeypatch.setenv("LANECHANGE_DEBUG", "1")
    monkeypatch.setattr(sims.evaluate, "evaluate", _failing_evaluate(RuntimeError("boom")))
    assert main(EVALUATE) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "RuntimeError: boom" in err


def test_ctrl_c_exits_130_with_one_line_and_no_output(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        tmp_path: Path) -> None:
    monkeypatch.setattr(sims.evaluate, "evaluate", _failing_evaluate(KeyboardInterrupt()))
    out = tmp_path / "out"
    assert_fails(["compare", "--planners", "idm-keep,idm-mobil", "--episodes", "1",
                  "--out", str(out)], capsys, 130, r"interrupted \(Ctrl-C\)")
    assert not out.exists() or not any(out.iterdir())


def test_ctrl_c_inside_a_real_run_exits_130(monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    """A Ctrl-C at the third planner call of a real episode: no CSV or JSON appears."""
    from planner.base import Planner

    calls = {"n": 0}
    plan = Planner.plan

    def interrupted_plan(self: Planner, observation: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return plan(self, observation)

    monkeypatch.setattr(Planner, "plan", interrupted_plan)
    code, line = run_cli([*EVALUATE, "--json", str(tmp_path / "s.json"),
                          "--csv", str(tmp_path / "e.csv")], capsys)
    assert code == 130 and "interrupted" in line
    assert list(tmp_path.iterdir()) == []


# -- 2. outputs ------------------------------------------------------------------------
def _count_runs(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    runs: list[Any] = []

    def evaluate(job: Any, *args: Any, **kwargs: Any) -> Any:
        runs.append(job)
        raise AssertionError("no episode may run when an input is bad")

    monkeypatch.setattr(sims.evaluate, "evaluate", evaluate)
    return runs


@pytest.mark.parametrize(("flag", "make", "patterns"), [
    ("--json", lambda d: d / "afile" / "s.json", (r"--json", r"afile is a file")),
    ("--csv", lambda d: d / "afile" / "deeper" / "e.csv", (r"--csv", r"afile is a file")),
    ("--json", lambda d: d, (r"--json", r"is a directory; expected a file")),
])
def test_unwritable_evaluate_outputs_are_refused_before_the_run(
        flag: str, make: Any, patterns: tuple[str, ...], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    runs = _count_runs(monkeypatch)
    assert_fails([*EVALUATE, flag, str(make(tmp_path))], capsys, 2, *patterns)
    assert runs == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_a_read_only_folder_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    runs = _count_runs(monkeypatch)
    assert_fails([*EVALUATE, "--json", str(folder / "s.json")], capsys, 2, r"not writable")
    assert runs == []


def test_compare_checks_every_name_and_the_out_folder_before_the_first_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    runs = _count_runs(monkeypatch)
    out = tmp_path / "cmp"
    assert_fails(["compare", "--planners", "idm-keep,hybird", "--episodes", "1",
                  "--out", str(out)], capsys, 2, r"unknown planner 'hybird'")
    bad = tmp_path / "bad.yaml"
    bad.write_text("env_config: {lanes_count: 3}\nsensing: {sauce: truth}\n")
    assert_fails(["compare", "--planners", "idm-keep", "--episodes", "1", "--scenario",
                  "nominal", str(bad), "--out", str(out)], capsys, 2, r"sauce")
    assert_fails(["compare", "--planners", "idm-keep", "--episodes", "1", "--scenario",
                  "nominal", "moon", "--out", str(out)], capsys, 2, r"unknown scenario 'moon'")
    (tmp_path / "afile").write_text("x")
    assert_fails(["compare", "--planners", "idm-keep", "--episodes", "1",
                  "--out", str(tmp_path / "afile")], capsys, 2, r"--out", r"is a file")
    assert runs == [] and not out.exists()


@pytest.mark.parametrize(("argv", "patterns"), [
    (["data", "simulate", "--out", "{d}/afile/x.csv", "--minutes", "1"], (r"--out", "afile")),
    (["data", "simulate", "--out", "{d}", "--minutes", "1"], (r"--out", r"is a directory")),
    (["eval-predictor", "--model", "m", "--data", "x.csv", "--json", "{d}/afile/m.json"],
     (r"--json", r"afile is a file")),
    (["train", "--model", "ffnn", "--data", "x.csv", "--history", "6", "--out",
      "{d}/afile"], (r"--out", r"is a file; expected a folder")),
    (["reproduce", "--train", "x.csv", "--test", "y.csv", "--out", "{d}/afile/r"],
     (r"--out", r"afile is a file")),
    (["demo", "--out", "{d}/afile"], (r"--out", r"is a file; expected a folder")),
])
def test_every_output_path_is_checked_first(argv: list[str], patterns: tuple[str, ...],
                                            tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    assert_fails([a.replace("{d}", str(tmp_path)) for a in argv], capsys, 2, *patterns)
    assert (tmp_path / "afile").read_text() == "x"


def test_json_outputs_are_strict_and_atomic(tmp_path: Path) -> None:
    from sims.report import write_json

    previous = os.umask(0o022)
    try:
        path = write_json({"rate": math.nan, "cost": [1.0, math.inf], "n": np.int64(3),
                           "ok": np.bool_(True)}, tmp_path / "s.json")
    finally:
        os.umask(previous)

    def refuse(token: str) -> None:
        raise AssertionError(f"non-standard JSON constant {token}")

    assert json.loads(path.read_text(), parse_constant=refuse) == {
        "rate": None, "cost": [1.0, None], "n": 3, "ok": True}
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]


def test_a_failed_write_leaves_neither_a_file_nor_a_temporary(tmp_path: Path) -> None:
    from predictors.outputs import atomic_path

    target = tmp_path / "table.txt"
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as temporary:
        temporary.write_text("half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_recorded_data_files_are_mode_0644(tmp_path: Path) -> None:
    from predictors.data.ngsim import write_ngsim
    from predictors.data.synthetic import synthetic_traffic

    previous = os.umask(0o022)
    try:
        path = write_ngsim(synthetic_traffic(3, 20)[0], tmp_path / "rec.csv")
    finally:
        os.umask(previous)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# -- 3. planner settings ---------------------------------------------------------------
@pytest.mark.parametrize(("yaml_text", "patterns"), [
    ("mpc: {desired_speed_mps: .nan}\n",
     (r"mpc\.desired_speed_mps: expected a finite number, got nan",)),
    ("mpc: {desired_speed_mps: .inf}\n", (r"mpc\.desired_speed_mps", r"got inf")),
    ("mpc: {min_gap_m: -50}\n", (r"mpc\.min_gap_m: expected a non-negative number, got -50",)),
    ("mpc: {horizon_steps: 100000}\n", (r"mpc\.horizon_steps: 100000 steps", r"30 s")),
    ("mpc: {dt_s: 1.0, horizon_steps: 40}\n", (r"mpc\.horizon_steps", r"\(40 s\)")),
    ("mpc: {osqp_eps: 0}\n", (r"mpc\.osqp_eps: expected a positive number",)),
    ("mpc: {desired_speed_mps: 50}\n", (r"mpc\.desired_speed_mps \(50\.0\) must not exceed",)),
    ("decision: {gap_scale_m: 0}\n", (r"decision\.gap_scale_m: expected a positive number",)),
    ("chance: {risk_budget: fast}\n", (r"chance\.risk_budget: expected float, got 'fast'",)),
    ("mpc: {horizon_stepz: 25}\n", (r"unknown key\(s\) \['horizon_stepz'\]",)),
    ("mpc: [1, 2\n", (r"is not valid YAML",)),
])
def test_bad_planner_settings_name_the_file_and_key(
        yaml_text: str, patterns: tuple[str, ...], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "planner.yaml"
    config.write_text(yaml_text)
    runs = _count_runs(monkeypatch)
    assert_fails(["evaluate", "--planner", "hybrid", "--episodes", "1", "--planner-config",
                  str(config)], capsys, 2, r"--planner-config", re.escape(str(config)),
                 *patterns)
    assert runs == []


def test_a_missing_planner_config_is_named(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert_fails(["evaluate", "--planner", "mpc-cv", "--planner-config",
                  str(tmp_path / "none.yaml")], capsys, 2, r"none\.yaml does not exist")


# -- 4. the planner in the loop ------------------------------------------------------
def test_planner_errors_are_counted_in_the_episode_csv_and_summary(tmp_path: Path) -> None:
    import csv

    from planner.base import Planner
    from planner.baselines import IDMPlanner
    from sims.episode import run_episode
    from sims.report import summarize, write_csv
    from sims.scenarios import load_scenario

    class EveryOtherStepFails(Planner):
        name = "flaky"

        def __init__(self) -> None:
            super().__init__()
            self.idm = IDMPlanner()
            self.calls = 0

        def _reset(self, lanes: Any) -> None:
            self.idm.reset(lanes)

        def _plan(self, observation: Any) -> Any:
            self.calls += 1
            if self.calls % 2 == 0:
                raise ZeroDivisionError("division by zero in a gap")
            return self.idm.plan(observation)

    result = run_episode(EveryOtherStepFails(), load_scenario("nominal"), seed=3,
                         duration_s=1.0)
    assert result.steps == 10 and result.planner_errors == 5 and result.fallbacks >= 5
    assert summarize([result])["planner_errors"] == 5
    with write_csv([result], tmp_path / "e.csv").open() as handle:
        assert next(csv.DictReader(handle))["planner_errors"] == "5"


# -- 7. scenarios -----------------------------------------------------------------------
@pytest.mark.parametrize(("yaml_text", "patterns"), [
    ("env_config: {duration: 0}\n",
     (r"env_config\.duration: expected a positive number of seconds, got 0",)),
    ("env_config: {duration: -40}\n", (r"env_config\.duration", r"got -40")),
    ("env_config: {lanes_count: 2.5}\n",
     (r"env_config\.lanes_count: expected a whole number from 1 to 10, got 2\.5",)),
    ("env_config: {lanes_count: 0}\n", (r"env_config\.lanes_count", r"got 0")),
    ("env_config: {policy_frequency: 0}\n", (r"env_config\.policy_frequency", r"got 0")),
    ("env_config: {policy_frequency: 5}\n",
     (r"policy_frequency: the closed loop decides at 10 Hz, got 5",)),
    ("env_config: {simulation_frequency: 15}\n",
     (r"simulation_frequency: 15 is not a multiple of policy_frequency 10",)),
    ("env_id: CartPole-v1\n", (r"env_id 'CartPole-v1' is not a highway-env environment",
                               r"no default_config")),
    ("env_id: moon-v0\n", (r"unknown env_id 'moon-v0'; highway-env offers",)),
    ("env_config: {vehicles_density: 1e9}\n",
     (r"env_config\.vehicles_density: expected a finite number", r"the string '1e9'",
      r"YAML 1\.1 reads 1e9 as text: write 1\.0e\+9")),
    ("env_config: {vehicles_density: 1.0e+9}\n",
     (r"env_config\.vehicles_density: expected a number in \(0, 10\]",)),
    ("env_config: {vehicles_density: dense}\n",
     (r"env_config\.vehicles_density", r"got the string 'dense'$")),
    ("env_config: {vehicles_count: 100000}\n",
     (r"env_config\.vehicles_count: expected a whole number from 0 to 500, got 100000",)),
    ("env_config: {duration: .nan}\n", (r"env_config\.duration: expected a finite number",)),
    ("traffic: {density_veh_per_km_per_lane: dense}\n",
     (r"traffic\.density_veh_per_km_per_lane: expected a finite number",)),
    ("sensing: {s_std_m: high}\n", (r"sensing\.s_std_m", r"'high'")),
])
def test_bad_scenario_values_name_the_file_and_key_before_highway_env_runs(
        yaml_text: str, patterns: tuple[str, ...], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml_text)
    runs = _count_runs(monkeypatch)
    assert_fails(["evaluate", "--planner", "idm-keep", "--episodes", "1", "--scenario",
                  str(scenario)], capsys, 2, re.escape(str(scenario)), *patterns)
    assert_fails(["data", "simulate", "--out", str(tmp_path / "x.csv"), "--minutes", "1",
                  "--scenario", str(scenario)], capsys, 2, *patterns)
    assert runs == [] and not (tmp_path / "x.csv").exists()


# -- 1. the CLI contract: training flags -------------------------------------------------
@pytest.fixture
def recorded_csv(tmp_path: Path) -> Path:
    from predictors.data.ngsim import write_ngsim
    from predictors.data.synthetic import synthetic_traffic

    return write_ngsim(synthetic_traffic(6, 60, lane_change_share=0.0, seed=2)[0],
                       tmp_path / "rec.csv")


@pytest.mark.parametrize(("extra", "patterns"), [
    (["--noise", "-1"], (r"--noise: expected a finite number >= 0, got -1\.0",)),
    (["--keep-multiplier", "nan"], (r"--keep-multiplier: expected a finite number > 0",)),
    (["--weight-decay", "inf"], (r"--weight-decay", r"inf")),
    (["--epochs", "0"], (r"epochs must be at least 1, got 0",)),
    ([], (r"rec\.csv: no left or right segment of 6 frames to train on",)),
])
def test_bad_training_inputs_exit_2_before_training(
        extra: list[str], patterns: tuple[str, ...], recorded_csv: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    assert_fails(["train", "--model", "ffnn", "--data", str(recorded_csv), "--history", "6",
                  "--out", str(tmp_path / "model"), *extra], capsys, 2, *patterns)
    assert not (tmp_path / "model").exists()


def test_reproduce_checks_its_model_names_and_test_data_first(
        recorded_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert_fails(["reproduce", "--train", str(recorded_csv), "--test", str(recorded_csv),
                  "--out", str(tmp_path / "r"), "--history-models", "sa-lstm,moon"], capsys, 2,
                 r"--history-models: unknown model\(s\) \['moon'\]")
    assert_fails(["reproduce", "--train", str(recorded_csv), "--test", str(recorded_csv),
                  "--out", str(tmp_path / "r")], capsys, 2,
                 r"rec\.csv: too little to score", r"0 lane change\(s\)")
    assert not (tmp_path / "r").exists()


@pytest.mark.skipif(__import__("importlib.util").util.find_spec("ray") is not None,
                    reason="Ray is installed")
def test_the_ray_backend_without_ray_exits_2(monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    runs = _count_runs(monkeypatch)
    assert_fails([*EVALUATE, "--backend", "ray"], capsys, 2, r"--backend ray needs Ray")
    assert runs == []
