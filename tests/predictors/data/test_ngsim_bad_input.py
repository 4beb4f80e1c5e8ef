"""Bad NGSIM files through the CLI: each exits 2 with one line naming the file, the
column and the problem (truncation, wrong units, impossible values, too little data)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest

from predictors.data.ngsim import FOOT_M, write_ngsim
from predictors.data.schema import make_trajectories
from predictors.data.synthetic import synthetic_traffic, vehicle_rows
from predictors.road import LaneLayout
from tests.cli_helpers import assert_fails

SHIPPED_MODEL = Path(__file__).resolve().parents[3] / "predictors" / "weights" / "sa_lstm.pt"


@pytest.fixture
def good_csv(tmp_path: Path) -> Path:
    trajectories, _ = synthetic_traffic(12, 80, lane_change_share=0.5, seed=3)
    return write_ngsim(trajectories, tmp_path / "good.csv")


def _edited(path: Path, edit: Callable[[pd.DataFrame], None]) -> Path:
    table = pd.read_csv(path)
    edit(table)
    out = path.with_name("bad.csv")
    table.to_csv(out, index=False)
    return out


def _set(column: str, row: int, value: float) -> Callable[[pd.DataFrame], None]:
    def edit(table: pd.DataFrame) -> None:
        table[column] = table[column].astype(float)
        table.loc[row, column] = value

    return edit


def test_the_good_file_is_read(good_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    assert main(["data", "stats", "--data", str(good_csv), "--json"]) == 0


def test_a_file_cut_off_mid_line_is_called_truncated(
        good_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = good_csv.read_bytes()
    cut = good_csv.with_name("cut.csv")
    cut.write_bytes(data[: len(data) // 2 + 7])
    assert_fails(["data", "stats", "--data", str(cut)], capsys, 2, r"cut\.csv",
                 r"last line \(data row \d+\) is cut off after \d+ of 25 fields",
                 r"truncated")


def test_a_complete_last_line_without_a_newline_is_fine(
        good_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sims.cli import main

    good_csv.write_bytes(good_csv.read_bytes().rstrip(b"\n"))
    assert main(["data", "stats", "--data", str(good_csv), "--json"]) == 0


@pytest.mark.parametrize(("edit", "patterns"), [
    (_set("v_Vel", 5, -30.0), (r"column 'v_Vel' has negative 1 value\(s\)", r"row 6")),
    (_set("v_Vel", 9, 1000.0), (r"'v_Vel' has 1 value\(s\).*above 230 ft/s \(70 m/s\)",)),
    (_set("Lane_ID", 3, 2.5), (r"column 'Lane_ID' has fractional", r"2\.5", r"whole-number")),
    (_set("Vehicle_ID", 0, 1.5), (r"column 'Vehicle_ID' has fractional",)),
    (lambda t: t.__setitem__("Frame_ID", -t["Frame_ID"] - 1),
     (r"column 'Frame_ID' has negative", r"negated")),
    (_set("Local_X", 4, float("nan")), (r"column 'Local_X' has 1 missing or non-numeric",)),
])
def test_impossible_values_are_named(good_csv: Path, capsys: pytest.CaptureFixture[str],
                                     edit: Callable[[pd.DataFrame], None],
                                     patterns: tuple[str, ...]) -> None:
    bad = _edited(good_csv, edit)
    assert_fails(["data", "stats", "--data", str(bad)], capsys, 2, r"bad\.csv", *patterns)


def _metric(table: pd.DataFrame) -> None:
    for column in ("Local_X", "Local_Y", "v_Length", "v_Width", "v_Vel", "v_Acc"):
        table[column] = table[column] * FOOT_M  # the same file, in metres


def test_a_metric_file_is_refused_with_the_unit_named(
        good_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _edited(good_csv, _metric)
    assert_fails(["data", "stats", "--data", str(bad)], capsys, 2,
                 r"lanes are 1\.1\d m wide", r"expected 2\.5-5\.5 m",
                 r"looks metric \(NGSIM columns are in feet\)")


def test_metric_vehicle_lengths_are_refused_on_a_one_lane_road(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lanes = LaneLayout.uniform(1, 3.7)
    table = pd.concat([vehicle_rows(i, 0, 40, 1, 25.0, lanes, s0_m=30.0 * i)
                       for i in range(1, 4)], ignore_index=True)
    path = write_ngsim(make_trajectories(table, lanes), tmp_path / "one_lane.csv")
    bad = _edited(path, _metric)
    assert_fails(["data", "stats", "--data", str(bad)], capsys, 2,
                 r"vehicles are 1\.46 m long", r"expected 3-20 m", r"looks metric")


def _write(tmp_path: Path, vehicles: list[pd.DataFrame], lanes: LaneLayout) -> Path:
    table = pd.concat(vehicles, ignore_index=True)
    return write_ngsim(make_trajectories(table, lanes), tmp_path / "small.csv")


@pytest.mark.skipif(not SHIPPED_MODEL.exists(), reason="the shipped weights are absent")
@pytest.mark.parametrize(("case", "patterns"), [
    ("one row", (r"1 vehicle\(s\), 0 lane change\(s\), 0 vehicle\(s\) with the model's 6",)),
    ("one vehicle", (r"1 vehicle\(s\), 1 lane change\(s\)",)),
    ("no lane change", (r"4 vehicle\(s\), 0 lane change\(s\)", r"macro F1 over 'keep'")),
])
def test_data_too_small_to_score_is_refused(case: str, patterns: tuple[str, ...],
                                            tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from predictors.data.synthetic import SyntheticLaneChange

    lanes = LaneLayout.uniform(3, 3.7)
    if case == "one row":
        path = _write(tmp_path, [vehicle_rows(1, 0, 1, 1, 25.0, lanes)], lanes)
    elif case == "one vehicle":
        change = SyntheticLaneChange(1, 1, 40, 4.0)
        # its lane-1 rows and its lane-2 rows lay out both lanes
        path = _write(tmp_path, [vehicle_rows(1, 0, 80, 1, 25.0, lanes, lane_change=change)],
                      LaneLayout.uniform(2, 3.7))
    else:
        path = _write(tmp_path, [vehicle_rows(i, 0, 60, 1 + i % 3, 25.0, lanes, s0_m=20.0 * i)
                                 for i in range(1, 5)], lanes)
    assert_fails(["eval-predictor", "--model", str(SHIPPED_MODEL), "--data", str(path)],
                 capsys, 2, r"small\.csv: too little to score", *patterns)

