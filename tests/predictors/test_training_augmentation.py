from __future__ import annotations

import numpy as np
import pytest

from predictors.data.synthetic import synthetic_traffic
from predictors.dataset import get_layout
from predictors.training import TrainSettings, prepare_recording, prepare_training_recordings


def test_neighbour_dropout_empties_slots_and_keeps_the_labels() -> None:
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


def test_fine_tuning_starts_from_the_checkpoint_and_refuses_another_layout(tmp_path) -> None:  # noqa: ANN001
    import torch

    from predictors.checkpoints import save_checkpoint
    from predictors.training import train_model

    trajectories, _ = synthetic_traffic(60, 120, lane_change_share=0.6, seed=0)
    base = TrainSettings(history=6, epochs=1, max_segments_per_class=200, batch_size=64,
                         learning_rate=0.003, augment_position_noise_m=0.0)
    recordings = prepare_training_recordings([trajectories], base)
    checkpoint, _ = train_model(recordings, base)
    path = save_checkpoint(checkpoint, tmp_path / "base.pt")
    # lr ~ 0: the fine-tuned weights stay the starting ones, normalisation included.
    tuned, _ = train_model(recordings, TrainSettings(**{
        **base.__dict__, "init_checkpoint": str(path), "learning_rate": 1e-12}))
    np.testing.assert_array_equal(tuned.normalisation.mean, checkpoint.normalisation.mean)
    for name, value in checkpoint.model.state_dict().items():
        torch.testing.assert_close(tuned.model.state_dict()[name], value, atol=1e-8, rtol=0)
    with pytest.raises(ValueError, match="feature layout"):
        train_model(recordings, TrainSettings(**{
            **base.__dict__, "layout": "presence", "init_checkpoint": str(path)}))
