from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictors.data.ngsim import read_ngsim, write_ngsim
from predictors.data.sumo_recorder import (
    SumoSettings,
    _wander,
    load_sumo_scenario,
    record_sumo_traffic,
    sumo_available,
)
from predictors.labelling import label_lane_changes

needs_sumo = pytest.mark.skipif(
    not sumo_available(), reason="SUMO not installed (pip install 'lanechange[sumo]')")
SHORT = SumoSettings(lanes_count=3, road_length_m=300.0, lead_in_m=150.0, exit_tail_m=100.0,
                     density_veh_per_km_per_lane=35.0, driver_types=4,
                     speed_gain_range=(1.5, 3.0))


@pytest.fixture(scope="module")
def recording():  # noqa: ANN201 - fixture
    return record_sumo_traffic(SHORT, minutes=0.5, seed=7)


@needs_sumo
def test_recording_is_10_hz_on_the_stretch_with_lane_ids_from_positions(recording) -> None:  # noqa: ANN001
    table = recording.table
    assert table["frame"].max() == 299
    np.testing.assert_allclose(table["time_s"], table["frame"] * 0.1)
    assert table["s_m"].between(-1.0, 301.0).all()  # 0.05 m position noise
    assert set(table["lane_id"].unique()) <= {1, 2, 3}
    # The lane id is the simulator's lane; wander and noise stay well inside it.
    lane_of_d = np.floor(table["d_m"] / SHORT.lane_width_m).astype(int) + 1
    assert (lane_of_d == table["lane_id"]).mean() > 0.97
    assert table["speed_mps"].between(0.0, 40.0).all()


@needs_sumo
def test_same_seed_same_table_and_lane_changes_are_labelled(recording) -> None:  # noqa: ANN001
    again = record_sumo_traffic(SHORT, minutes=0.5, seed=7)
    assert again.table.equals(recording.table)
    labels = label_lane_changes(recording)
    assert len(labels.lane_changes) > 0, "SUMO drivers changed no lane in 30 s"


@needs_sumo
def test_record_fraction_leaves_vehicles_out_and_round_trips_through_ngsim(
        tmp_path: Path, recording) -> None:  # noqa: ANN001
    fewer = record_sumo_traffic(
        SumoSettings(**{**SHORT.__dict__, "record_fraction": 0.4}), minutes=0.5, seed=7)
    assert fewer.vehicle_count < 0.6 * recording.vehicle_count
    back = read_ngsim(write_ngsim(recording, tmp_path / "sumo.csv", location="sumo:test"))
    assert len(back) == len(recording)
    np.testing.assert_allclose(back.table["d_m"], recording.table["d_m"], atol=1e-3)


def test_wander_has_the_asked_std_and_correlation_time() -> None:
    rng = np.random.default_rng(0)
    std = np.full(2000, 0.3)
    tau = np.full(2000, 10.0)
    x = rng.normal(0.0, 0.3, 2000)
    steps = [x := _wander(x, std, rng, tau) for _ in range(100)]
    assert np.std(steps[-1]) == pytest.approx(0.3, rel=0.1)
    # 10 s correlation time: after 10 s (100 frames) the correlation is e^-1.
    lag = np.corrcoef(steps[0], steps[-1])[0, 1]
    assert lag == pytest.approx(np.exp(-99 / 100), abs=0.08)


def test_settings_reject_bad_values_by_name(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="record_fraction"):
        SumoSettings(record_fraction=0.0)
    with pytest.raises(ValueError, match="lane_change_model"):
        SumoSettings(lane_change_model="MOBIL")
    with pytest.raises(ValueError, match="car_following_models"):
        SumoSettings(car_following_models=("Gipps",))
    bad = tmp_path / "bad.yaml"
    bad.write_text("sumo:\n  lane_widht_m: 3.5\n")
    with pytest.raises(ValueError, match="lane_widht_m"):
        load_sumo_scenario(bad)
    good = tmp_path / "good.yaml"
    good.write_text("description: x\nsumo:\n  wander_std_range_m: [0.1, 0.2]\n")
    name, settings = load_sumo_scenario(good)
    assert name == "good" and settings.wander_std_range_m == (0.1, 0.2)


def test_shipped_sumo_scenarios_load() -> None:
    folder = Path(__file__).resolve().parents[3] / "predictors" / "weights" / "scenarios"
    files = sorted(folder.glob("sumo_*.yaml"))
    assert len(files) >= 5
    for path in files:
        load_sumo_scenario(path)
