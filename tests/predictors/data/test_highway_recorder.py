from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from predictors.data.highway_recorder import (
    RecorderSettings,
    record_highway_traffic,
    stop_reversing,
)
from predictors.data.ngsim import read_ngsim, write_ngsim

SHORT = RecorderSettings(lanes_count=3, road_length_m=300.0, density_veh_per_km_per_lane=25.0)


@pytest.fixture(scope="module")
def recording():  # noqa: ANN201 - fixture
    return record_highway_traffic(SHORT, minutes=0.5, seed=11)


def test_recording_is_10_hz_on_the_recorded_stretch(recording) -> None:  # noqa: ANN001
    table = recording.table
    assert table["frame"].max() == 299  # 30 s at 10 Hz
    np.testing.assert_allclose(table["time_s"], table["frame"] * 0.1)
    assert table["s_m"].between(0.0, 300.0).all()
    assert set(table["lane_id"].unique()) <= {1, 2, 3}
    assert set(table["driver_style"].unique()) <= {"idm", "aggressive", "defensive"}
    # Speeds stay physical: highway traffic, no wreckage.
    assert table["speed_mps"].between(0.0, 45.0).all()


def test_vehicles_enter_and_leave_the_section(recording) -> None:  # noqa: ANN001
    spans = recording.table.groupby("vehicle_id")["frame"].agg(["min", "max"])
    assert (spans["min"] > 0).any(), "no vehicle entered after the start"
    assert (spans["max"] < 299).any(), "no vehicle left before the end"
    entered = spans.index[spans["min"] > 0]
    first_s = recording.table.groupby("vehicle_id")["s_m"].first()
    # Vehicles enter upstream of the lead-in and cross s = 0 (its end) at speed.
    assert (first_s[entered] < 5.0).all(), "entering vehicles appear at the upstream end"


def _lane_change_positions(table: pd.DataFrame) -> np.ndarray:
    table = table.sort_values(["vehicle_id", "frame"])
    changed = (table["lane_id"].diff() != 0) & (table["vehicle_id"].diff() == 0)
    return table.loc[changed, "s_m"].to_numpy()


def test_lane_changes_do_not_cluster_where_the_recording_starts() -> None:
    # Recorded from the entry on, vehicles entering an empty road change lanes
    # at once: the first sixth of the section held almost half the changes.
    settings = RecorderSettings(lanes_count=3, road_length_m=300.0,
                                density_veh_per_km_per_lane=25.0)
    shares = {}
    for lead_in in (0.0, settings.lead_in_m):
        table = record_highway_traffic(dataclasses.replace(settings, lead_in_m=lead_in),
                                       minutes=1.0, seed=11).table
        at = _lane_change_positions(table)
        assert at.size >= 5
        shares[lead_in] = float((at < 50.0).mean())
    assert shares[0.0] > 0.4
    assert shares[settings.lead_in_m] < 0.3


def test_lead_in_is_simulated_but_not_recorded() -> None:
    settings = RecorderSettings(lanes_count=2, road_length_m=150.0, lead_in_m=100.0)
    table = record_highway_traffic(settings, minutes=0.1, seed=2).table
    assert table["s_m"].between(0.0, 150.0).all()
    assert settings.simulated_length_m == 100.0 + 150.0 + settings.exit_tail_m
    with pytest.raises(ValueError, match="lead_in_m must be >= 0"):
        RecorderSettings(lead_in_m=-1.0)


class _Stub:
    def __init__(self, speed: float, acceleration: float) -> None:
        self.speed = speed
        self.action = {"acceleration": acceleration}


def test_stopped_vehicles_do_not_reverse() -> None:
    creeping, braking = _Stub(-0.4, -3.0), _Stub(8.0, -3.0)
    stop_reversing([creeping, braking])
    assert creeping.speed == 0.0 and creeping.action["acceleration"] == 0.0
    assert braking.speed == 8.0 and braking.action["acceleration"] == -3.0


@pytest.mark.filterwarnings("ignore:.*crashed")
def test_congested_traffic_stands_still_but_never_backs_up() -> None:
    # Dense, slow traffic (train_e-like): highway-env's IDM used to reach -3.2 m/s.
    jam = RecorderSettings(lanes_count=2, road_length_m=200.0, lead_in_m=100.0,
                           density_veh_per_km_per_lane=90.0,
                           desired_speed_range_mps=(8.0, 14.0))
    speed = record_highway_traffic(jam, minutes=0.5, seed=7).table["speed_mps"]
    assert speed.min() >= 0.0
    assert speed.min() == pytest.approx(0.0, abs=1.0)  # it does come to a stop


def test_lateral_position_matches_the_lane(recording) -> None:  # noqa: ANN001
    table = recording.table
    lane_under = recording.lanes.lane_at(table["d_m"].to_numpy())
    assert (lane_under == table["lane_id"].to_numpy()).mean() > 0.99


def test_same_seed_same_traffic_other_seed_other_traffic() -> None:
    settings = RecorderSettings(lanes_count=2, road_length_m=200.0)
    first = record_highway_traffic(settings, minutes=0.1, seed=3).table
    again = record_highway_traffic(settings, minutes=0.1, seed=3).table
    other = record_highway_traffic(settings, minutes=0.1, seed=4).table
    pd.testing.assert_frame_equal(first, again)
    assert not first["s_m"].equals(other["s_m"])


def test_recorder_writer_reader_round_trip(recording, tmp_path: Path) -> None:  # noqa: ANN001
    path = write_ngsim(recording, tmp_path / "sim.csv")
    again = read_ngsim(path, lanes=recording.lanes)
    np.testing.assert_allclose(again.table["s_m"], recording.table["s_m"], atol=1e-4)
    np.testing.assert_array_equal(again.table["lane_id"], recording.table["lane_id"])
    np.testing.assert_array_equal(again.table["preceding_id"], recording.table["preceding_id"])
    assert (again.table["driver_style"] == recording.table["driver_style"]).all()
    # The inferred layout is the recorded one within centimetres.
    np.testing.assert_allclose(read_ngsim(path).lanes.boundaries_m,
                               recording.lanes.boundaries_m, atol=0.1)


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match=r"traffic: unknown key\(s\) \['lane_count'\]"):
        RecorderSettings.from_dict({"lane_count": 3})
    with pytest.raises(ValueError, match=r"unknown driver style\(s\) \['reckless'\]"):
        RecorderSettings(driver_mix={"reckless": 1.0})
    with pytest.raises(ValueError, match="minutes must be positive"):
        record_highway_traffic(SHORT, minutes=0.0, seed=0)
