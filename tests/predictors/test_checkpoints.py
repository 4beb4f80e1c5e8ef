from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from predictors.calibration import Calibration
from predictors.checkpoints import load_checkpoint, save_checkpoint, write_calibration
from predictors.dataset import get_layout
from tests.predictors._intent_fixtures import tiny_checkpoint


def test_round_trip_keeps_outputs_config_layout_and_normalisation(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    path = save_checkpoint(checkpoint, tmp_path / "run")
    assert path.name == "model.pt"
    loaded = load_checkpoint(tmp_path / "run", history=6, layout="lane_relative")
    assert loaded.layout == checkpoint.layout
    assert loaded.settings["seed"] == 0
    np.testing.assert_array_equal(loaded.normalisation.std, checkpoint.normalisation.std)
    x = torch.randn(4, 6, len(checkpoint.layout.features))
    with torch.no_grad():
        torch.testing.assert_close(loaded.model(x), checkpoint.model(x))


def test_wrong_history_is_refused_naming_both(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    save_checkpoint(checkpoint, tmp_path / "m.pt")
    with pytest.raises(ValueError, match=r"history length 6 frames, but history length 12"):
        load_checkpoint(tmp_path / "m.pt", history=12)


def test_wrong_feature_layout_is_refused_naming_both(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    save_checkpoint(checkpoint, tmp_path / "m.pt")
    with pytest.raises(ValueError, match=r"feature layout 'lane_relative'.*'paper' was asked"):
        load_checkpoint(tmp_path / "m.pt", layout="paper")
    with pytest.raises(ValueError, match="feature layout"):
        load_checkpoint(tmp_path / "m.pt", layout=get_layout("paper"))


def test_not_a_checkpoint_is_refused(tmp_path: Path) -> None:
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a lanechange intent checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_calibration_survives_save_and_load_with_weights_only(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    calibrated = replace(checkpoint, calibration=Calibration(1.7, (-0.9, 1.8, -0.9)))
    path = save_checkpoint(calibrated, tmp_path / "m.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["calibration"] == {"temperature": 1.7, "class_offsets": [-0.9, 1.8, -0.9]}
    assert load_checkpoint(path).calibration == Calibration(1.7, (-0.9, 1.8, -0.9))


def test_a_checkpoint_without_calibration_loads_with_none(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    path = save_checkpoint(replace(checkpoint, calibration=None), tmp_path / "m.pt")
    payload = torch.load(path, weights_only=True)
    del payload["calibration"]  # as written before calibrations existed
    torch.save(payload, path)
    assert load_checkpoint(path).calibration is None


@pytest.mark.parametrize(
    ("stored", "message"),
    [({"temperature": 0.0, "class_offsets": [0.0, 0.0, 0.0]}, "temperature must be positive"),
     ({"temperature": -2.0, "class_offsets": [0.0, 0.0, 0.0]}, "temperature must be positive"),
     ({"temperature": float("nan"), "class_offsets": [0.0, 0.0, 0.0]}, "finite"),
     ({"temperature": 1.0, "class_offsets": [0.0, float("nan"), 0.0]}, "finite"),
     ({"temperature": 1.0, "class_offsets": [0.0, 0.0]}, "3 values"),
     ({"temperature": 1.0}, r"missing \['class_offsets'\]")],
)
def test_an_invalid_stored_calibration_is_refused_naming_the_file(
        tmp_path: Path, stored: dict, message: str) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    path = save_checkpoint(checkpoint, tmp_path / "m.pt")
    payload = torch.load(path, weights_only=True)
    payload["calibration"] = stored
    torch.save(payload, path)
    with pytest.raises(ValueError, match=rf"{path}: invalid calibration: .*{message}"):
        load_checkpoint(path)


def test_write_calibration_changes_only_the_calibration(tmp_path: Path) -> None:
    checkpoint, _ = tiny_checkpoint("sa-lstm")
    path = save_checkpoint(replace(checkpoint, calibration=None), tmp_path / "m.pt")
    before = torch.load(path, weights_only=True)
    fitted = Calibration(0.8, (0.1, 0.2, -0.3))
    out = write_calibration(path, fitted, provenance={"data": ["val.csv"]})
    assert out == path
    after = torch.load(path, weights_only=True)
    assert after["calibration"] == fitted.to_dict()
    assert after["provenance"]["calibration"] == {"data": ["val.csv"]}
    assert after["state_dict"].keys() == before["state_dict"].keys()
    for name, tensor in before["state_dict"].items():
        assert torch.equal(after["state_dict"][name], tensor), name
    for key in ("format", "model", "history", "layout", "settings"):
        assert after[key] == before[key]
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temporary file left
    # to another file, the source untouched; None removes a calibration
    other = write_calibration(path, None, tmp_path / "copy.pt")
    assert load_checkpoint(other).calibration is None
    assert load_checkpoint(path).calibration == fitted
