from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from predictors.evaluation import (
    classification_metrics,
    format_table_i,
    lead_times,
    persistent_lead_times,
)
from predictors.labelling import Labels, Runs
from predictors.messages import KEEP, LEFT, RIGHT


def test_metrics_on_hand_made_predictions() -> None:
    y_true = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 2, 2])
    y_pred = np.array([0, 0, 0, 1, 1, 1, 1, 1, 2, 0, 2, 1])
    m = classification_metrics(y_true, y_pred)
    assert m["counts"] == [[3, 1, 0], [1, 4, 1], [0, 1, 1]]
    assert m["confusion"][0] == pytest.approx([0.75, 0.25, 0.0])
    assert m["accuracy"] == pytest.approx(8 / 12)
    assert m["per_class"]["left"]["precision"] == pytest.approx(0.75)
    assert m["per_class"]["right"]["recall"] == pytest.approx(0.5)
    assert m["macro_recall"] == pytest.approx((0.75 + 4 / 6 + 0.5) / 3)
    f1_keep = 2 * (4 / 6) * (4 / 6) / (4 / 6 + 4 / 6)
    f1_right = 2 * 0.5 * 0.5 / 1.0
    assert m["macro_f1"] == pytest.approx((0.75 + f1_keep + f1_right) / 3)
    assert m["per_class"]["keep"]["support"] == 6
    # Equal priors: left precision = 0.75 / (0.75 + 1/6 + 0).
    b_left = 2 * (0.75 / (0.75 + 1 / 6)) * 0.75 / ((0.75 / (0.75 + 1 / 6)) + 0.75)
    assert m["balanced_macro_f1"] > b_left / 3
    assert "| SA-LSTM | left | 75.00% | 25.00% | 0.00% |" in format_table_i({"SA-LSTM": m})


def _labels(n: int, changes: list[tuple[int, str, int, int]]) -> Labels:
    frame = pd.DataFrame(changes, columns=["change_row", "direction", "start_row", "end_row"])
    frame["vehicle_id"] = 1
    return Labels(np.full(n, KEEP), np.zeros(n), np.zeros(n), frame,
                  Runs(np.zeros(n, dtype=int), np.full(n, n)))


def test_lead_time_is_from_the_first_of_three_consecutive_predictions() -> None:
    labels = _labels(100, [(50, "left", 45, 55), (90, "right", 85, 95)])
    predicted = np.full(100, KEEP)
    predicted[30:32] = LEFT          # only two in a row: not a prediction point
    predicted[35:52] = LEFT          # prediction point 35 -> lead 1.5 s
    predicted[89:92] = RIGHT         # prediction point 89 -> lead 0.1 s
    leads = lead_times(predicted, labels)
    assert leads == pytest.approx([1.5, 0.1])


def test_undetected_and_late_predictions_have_no_lead_time() -> None:
    labels = _labels(100, [(50, "left", 45, 55)])
    predicted = np.full(100, KEEP)
    predicted[51:60] = LEFT  # starts after the lane-change point
    assert np.isnan(lead_times(predicted, labels)[0])
    predicted[:] = RIGHT  # wrong direction
    assert np.isnan(lead_times(predicted, labels)[0])


def test_persistent_lead_time_ignores_an_early_false_alarm() -> None:
    labels = _labels(100, [(50, "left", 45, 55)])
    predicted = np.full(100, KEEP)
    predicted[20:24] = LEFT  # a false alarm 3 s early
    predicted[44:53] = LEFT
    assert lead_times(predicted, labels)[0] == pytest.approx(3.0)
    assert persistent_lead_times(predicted, labels)[0] == pytest.approx(0.6)
