"""The calibration step of training: fitted on every step of the validation vehicles."""

from __future__ import annotations

import numpy as np

from predictors.labelling import make_segments
from predictors.training import split_vehicles
from tests.predictors._intent_fixtures import tiny_checkpoint, tiny_recording


def test_training_fits_the_calibration_on_every_step_of_the_validation_vehicles() -> None:
    checkpoint, log = tiny_checkpoint("sa-lstm")
    fit = log["calibration"]
    assert checkpoint.calibration is not None
    assert fit["calibration"] == checkpoint.calibration.to_dict()
    assert checkpoint.provenance["calibration"] == fit
    # not the balanced validation segments: every window of the held-out vehicles
    recording = tiny_recording()
    mask = split_vehicles(recording.trajectories, 0.1, seed=0)
    every_step = make_segments(recording.labels, 6, mask)
    assert fit["rows"] == len(every_step) > sum(log["val_segments"].values())
    counts = every_step.counts()
    assert fit["class_frequencies"]["keep"] == counts["keep"] / len(every_step)
    assert fit["class_frequencies"]["keep"] > 1 / 3  # unbalanced, as the traffic is
    # the fit minimises the NLL of those rows: never worse than the plain softmax
    assert fit["after"]["nll"] <= fit["before"]["nll"] + 1e-9
    assert np.isfinite(fit["after"]["ece"])
