from __future__ import annotations

import numpy as np
import pytest

from predictors.data.synthetic import synthetic_traffic
from predictors.dataset import get_layout
from predictors.training import TrainSettings, prepare_recording, prepare_training_recordings


def test_neighbour_dropout_empties_slots_at_the_asked_rate_and_keeps_the_labels() -> None:
    trajectories, _ = synthetic_traffic(60, 150, seed=5)
    layout = get_layout("presence")
    flags = [layout.features.index(f"present_{s}") for s in ("front", "rear")]
    clean = prepare_recording(trajectories, layout)
    dropped = prepare_recording(trajectories, layout, seed=3, neighbour_dropout=0.5)
    np.testing.assert_array_equal(clean.labels.label, dropped.labels.label)
    seen = clean.matrix[:, flags].mean()
    assert seen > 0.3
    # A hidden neighbour leaves its slot empty or reveals the next vehicle further on:
    # slots only empty out, gaps only grow.
    assert dropped.matrix[:, flags].mean() < seen - 0.05
    assert (dropped.matrix[:, flags] <= clean.matrix[:, flags]).all()
    gaps = [layout.features.index(f"gap_or_neutral_{s}_m") for s in ("front", "rear")]
    both = (clean.matrix[:, flags] > 0) & (dropped.matrix[:, flags] > 0)
    assert (dropped.matrix[:, gaps][both] >= clean.matrix[:, gaps][both] - 1e-4).all()
    # The ego's own features are untouched.
    ego = slice(0, len(layout.group("ego")))
    np.testing.assert_array_equal(dropped.matrix[:, ego], clean.matrix[:, ego])


def test_training_copies_share_their_source() -> None:
    trajectories, _ = synthetic_traffic(20, 60, seed=1)
    settings = TrainSettings(layout="presence", augment_position_noise_m=0.3,
                             neighbour_dropout=0.4)
    copies = prepare_training_recordings([trajectories, trajectories], settings)
    assert [c.source for c in copies] == [0, 0, 0, 1, 1, 1]
    with pytest.raises(ValueError, match="neighbour_dropout"):
        TrainSettings(neighbour_dropout=1.0)
