"""Tiny synthetic recordings and trained models shared by the predictor tests."""

from __future__ import annotations

from functools import cache

from predictors.checkpoints import Checkpoint
from predictors.data.synthetic import synthetic_traffic
from predictors.dataset import get_layout
from predictors.training import Recording, TrainSettings, prepare_recording, train_model


@cache
def tiny_recording(layout: str = "lane_relative", seed: int = 0) -> Recording:
    trajectories, _ = synthetic_traffic(60, 120, lane_change_share=0.6, seed=seed)
    return prepare_recording(trajectories, get_layout(layout))


@cache
def tiny_checkpoint(model: str = "sa-lstm", history: int = 6, epochs: int = 2,
                    seed: int = 0) -> tuple[Checkpoint, dict]:
    settings = TrainSettings(model=model, history=history, epochs=epochs, seed=seed,
                             max_segments_per_class=300, batch_size=64, learning_rate=0.003)
    return train_model([tiny_recording(settings.layout_name)], settings)
