"""Tracking figures against ground truth: CLEAR-MOT matching, id switches, AUC."""

from __future__ import annotations

import numpy as np
import pytest

from predictors.messages import Track
from predictors.tracking.metrics import TrackingEvaluator
from predictors.tracking.sensing import Detections, TrueStates


def _track(track_id: int, s: float, d: float, p_change: float | None = None) -> Track:
    mean = np.array([s, d, 25.0, 0.0])
    return Track(track_id, mean, np.eye(4), np.r_[0.0, mean][None],
                 lane_change_probability=p_change)


def test_evaluator_counts_an_id_switch_and_coverage() -> None:
    truth = TrueStates(*(np.array([v]) for v in (5, 10.0, 6.0, 25.0, 0.0, 5.0, 2.0)))
    no_detections = Detections.from_array(np.zeros((0, 4)))
    evaluator = TrackingEvaluator(radius_m=60.0)
    evaluator.add_scan(truth, 0.0, [_track(1, 10.5, 6.0)], no_detections, 0.1)
    evaluator.add_scan(truth, 0.0, [_track(1, 10.2, 6.1), _track(2, 10.0, 6.0)],
                       no_detections, 0.1)  # keeps track 1 while it stays close
    evaluator.add_scan(truth, 0.0, [_track(2, 10.0, 6.0)], no_detections, 0.1)  # switch
    evaluator.add_scan(truth, 0.0, [], no_detections, 0.1)  # uncovered
    figures = evaluator.figures()
    assert figures.id_switches == 1
    assert figures.coverage == pytest.approx(0.75)
    assert figures.pos_rmse_m == pytest.approx(np.sqrt((0.25 + 0.05 + 0.0) / 3))


def test_lane_change_auc_ranks_lateral_movers_first() -> None:
    evaluator = TrackingEvaluator(radius_m=60.0, lane_change_speed_mps=0.3)
    no_detections = Detections.from_array(np.zeros((0, 4)))
    truth = TrueStates(*(np.array(v) for v in ([1, 2, 3], [0.0, 20.0, 40.0], [6.0, 6.0, 6.0],
                                               [25.0] * 3, [1.0, 0.0, 0.0], [5.0] * 3,
                                               [2.0] * 3)))
    tracks = [_track(1, 0.0, 6.0, 0.9), _track(2, 20.0, 6.0, 0.1), _track(3, 40.0, 6.0, 0.9)]
    evaluator.add_scan(truth, 0.0, tracks, no_detections, 0.1)
    # One mover scored 0.9; keepers scored 0.1 and 0.9 (a tie counts half).
    assert evaluator.figures().lane_change_auc == pytest.approx(0.75)
