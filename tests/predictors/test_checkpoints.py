from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from predictors.checkpoints import load_checkpoint, save_checkpoint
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
