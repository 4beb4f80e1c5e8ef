from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from predictors.data.ngsim import FOOT_M, NGSIM_COLUMNS, read_ngsim, write_ngsim
from predictors.data.synthetic import synthetic_traffic
from predictors.road import LaneLayout


def read_quietly(path: Path, **kwargs: object):  # noqa: ANN201 - test helper
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_ngsim(path, **kwargs)  # type: ignore[arg-type]


def test_peachtree_rows_read_end_to_end(peachtree_csv: Path) -> None:
    with pytest.warns(UserWarning, match="duplicated"):
        trajectories = read_ngsim(peachtree_csv, location="Peachtree")
    table = trajectories.table
    assert trajectories.vehicle_count == 223
    assert table["frame"].min() == 45 and table["frame"].max() == 8844
    # Descending Frame_ID rows come out ascending per vehicle.
    assert (table.groupby("vehicle_id")["frame"].diff().dropna() > 0).all()
    # Feet to metres: vehicle 352's first published row has Local_Y 0 ft, v_Vel 33.96 ft/s.
    first = table[(table.vehicle_id == 352) & (table.frame == 3380)].iloc[0]
    assert first["speed_mps"] == pytest.approx(33.96 * FOOT_M)
    assert first["length_m"] == pytest.approx(15 * FOOT_M)
    assert set(table["lane_id"].unique()) <= set(trajectories.lanes.lane_ids)


def test_write_then_read_gives_back_the_table(tmp_path: Path) -> None:
    original, _ = synthetic_traffic(40, 120, seed=3)
    path = write_ngsim(original, tmp_path / "out.csv")
    again = read_ngsim(path, lanes=original.lanes)
    for column in ("s_m", "d_m", "speed_mps", "acceleration_mps2", "length_m"):
        np.testing.assert_allclose(again.table[column], original.table[column], atol=1e-4)
    for column in ("vehicle_id", "frame", "lane_id", "vehicle_class"):
        np.testing.assert_array_equal(again.table[column], original.table[column])
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == NGSIM_COLUMNS


def test_inferred_lane_layout_matches_the_written_lanes(tmp_path: Path) -> None:
    original, _ = synthetic_traffic(60, 100, lanes=LaneLayout.uniform(4, 3.5), seed=1)
    again = read_ngsim(write_ngsim(original, tmp_path / "out.csv"))
    np.testing.assert_allclose(again.lanes.boundaries_m, original.lanes.boundaries_m, atol=0.05)


def _ngsim_frame(rows: int = 3) -> pd.DataFrame:
    return pd.DataFrame({
        "Vehicle_ID": [1] * rows, "Frame_ID": np.arange(rows), "Local_X": [6.0] * rows,
        "Local_Y": np.arange(rows) * 3.0, "v_Length": 15.0, "v_Width": 6.0, "v_Class": 2,
        "v_Vel": 30.0, "v_Acc": 0.0, "Lane_ID": 1, "Location": "us-101",
    })


def test_a_missing_column_is_named(tmp_path: Path) -> None:
    path = tmp_path / "no_lane.csv"
    _ngsim_frame().drop(columns=["Lane_ID"]).to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"missing NGSIM column\(s\) \['Lane_ID'\]"):
        read_ngsim(path)


def test_column_names_are_matched_without_case(tmp_path: Path) -> None:
    path = tmp_path / "lower.csv"
    frame = _ngsim_frame()
    frame.columns = [c.lower() for c in frame.columns]
    frame.to_csv(path, index=False)
    assert len(read_ngsim(path)) == 3


def test_nan_in_a_required_column_names_column_and_row(tmp_path: Path) -> None:
    path = tmp_path / "nan.csv"
    frame = _ngsim_frame()
    frame.loc[1, "v_Vel"] = np.nan
    frame.to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"'v_Vel' has 1 missing.*row 2"):
        read_ngsim(path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "is empty"),
        (b"\n\n", "is empty"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a CSV text file"),
        (b"just some words\nand more words\n", "missing NGSIM column"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        read_ngsim(path)


def test_header_without_rows(tmp_path: Path) -> None:
    path = tmp_path / "header.csv"
    _ngsim_frame(0).to_csv(path, index=False)
    with pytest.raises(ValueError, match="no data rows"):
        read_ngsim(path)


def test_missing_file() -> None:
    with pytest.raises(FileNotFoundError, match="no such trajectory file"):
        read_ngsim("/nonexistent/trajectories.csv")


def test_locations_are_filtered_and_an_unknown_one_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "two.csv"
    other = _ngsim_frame().assign(Location="i-80", Vehicle_ID=2)
    pd.concat([_ngsim_frame(), other]).to_csv(path, index=False)
    with pytest.raises(ValueError, match="several locations"):
        read_ngsim(path)
    assert read_ngsim(path, location="I-80").table["vehicle_id"].unique().tolist() == [2]
    with pytest.raises(ValueError, match=r"unknown location 'lankershim'.*\['i-80', 'us-101'\]"):
        read_ngsim(path, location="lankershim")


def test_failed_write_leaves_the_existing_file_intact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    trajectories, _ = synthetic_traffic(5, 20, seed=0)
    path = write_ngsim(trajectories, tmp_path / "kept.csv")
    before = path.read_bytes()

    def failing_to_csv(self: pd.DataFrame, *args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_csv", failing_to_csv)
    with pytest.raises(OSError, match="disk full"):
        write_ngsim(trajectories, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["kept.csv"]


def test_inferred_lines_follow_the_lane_ids_when_drivers_keep_off_the_centre() -> None:
    from predictors.data.schema import estimate_lane_layout

    # US-101-like: lane ids from position (12 ft lanes), drivers biased towards
    # different sides in each lane, so the median positions are not the centres.
    rng = np.random.default_rng(0)
    width = 3.6576
    lane = rng.integers(1, 5, 20_000)
    bias = np.array([0.0, -0.6, 0.5, -0.3, 0.4])[lane]
    d = np.clip((lane - 0.5) * width + bias + rng.normal(0, 0.9, lane.size),
                (lane - 1) * width + 0.01, lane * width - 0.01)
    layout = estimate_lane_layout(lane, d)
    np.testing.assert_allclose(layout.boundaries_m[1:-1], width * np.arange(1, 4), atol=0.02)
