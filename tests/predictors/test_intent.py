from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictors.intent import DEFAULT_DSA_DLC, DEFAULT_SA_LSTM, LearnedIntentModel
from predictors.messages import INTENT_LABELS, Track
from predictors.road import LaneLayout
from tests.predictors._intent_fixtures import tiny_checkpoint

NGSIM_SAMPLE = (Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ngsim"
                / "peachtree_first_10000.csv")


def _track(track_id: int, lane: int, s0: float, lanes: LaneLayout, drift_mps: float = 0.0,
           rows: int = 30) -> Track:
    t = np.arange(rows) * 0.1
    d = float(lanes.lane_center_m(lane)) + drift_mps * t
    history = np.column_stack([t, s0 + 25.0 * t, d, np.full(rows, 25.0),
                               np.full(rows, drift_mps)])
    return Track(track_id, history[-1, 1:], np.eye(4) * 0.1, history)


def test_learned_model_returns_one_distribution_per_track_in_one_pass() -> None:
    lanes = LaneLayout.uniform(3, 3.7)
    sa, _ = tiny_checkpoint("sa-lstm", epochs=3)
    dsa, _ = tiny_checkpoint("dsa-dlc", history=8, epochs=2)
    model = LearnedIntentModel(sa, dsa)
    tracks = [_track(10 + k, 1 + k % 3, 20.0 * k, lanes) for k in range(12)]
    tracks.append(_track(99, 2, 500.0, lanes, drift_mps=-1.5, rows=5))  # short history
    ego = _track(0, 2, 130.0, lanes)
    out = model.predict(tracks, lanes, ego=ego)
    assert sorted(out) == sorted(t.track_id for t in tracks)
    for intent in out.values():
        assert intent.probabilities.sum() == pytest.approx(1.0)
        assert 0.0 <= intent.aggressiveness <= 1.0
    # The vehicle drifting left at 1.5 m/s is more likely to change left than one cruising.
    assert out[99].probability("left") > out[11].probability("left")
    # Styles are cached between refreshes; a fresh model gives the same first answer.
    again = LearnedIntentModel(sa, dsa, style_refresh_steps=1).predict(tracks, lanes, ego=ego)
    assert again[12].aggressiveness == pytest.approx(out[12].aggressiveness)
    with pytest.raises(ValueError, match="ego track id 10"):
        model.predict(tracks, lanes, ego=_track(10, 2, 0.0, lanes))


def test_shipped_weights_load_and_predict() -> None:
    if not (DEFAULT_SA_LSTM.exists() and DEFAULT_DSA_DLC.exists()):
        pytest.skip("shipped weights predictors/weights/*.pt are absent")
    from predictors.intent import load_default_intent_model

    model = load_default_intent_model()
    lanes = LaneLayout.uniform(4, 3.7)
    tracks = [_track(k + 1, 1 + k % 4, 15.0 * k, lanes) for k in range(20)]
    out = model.predict(tracks, lanes)
    assert len(out) == 20
    assert all(i.probability("keep") > 0.5 for i in out.values())  # all cruising in lane


@pytest.mark.filterwarnings("ignore:.*duplicated")
def test_real_ngsim_rows_run_through_the_whole_pipeline() -> None:
    if not NGSIM_SAMPLE.exists():
        pytest.skip(f"NGSIM sample not found at {NGSIM_SAMPLE} (../shared from the repo root)")
    from predictors.data.ngsim import read_ngsim
    from predictors.evaluation import evaluate_predictions, predict_rows
    from predictors.training import prepare_recording

    checkpoint, _ = tiny_checkpoint("sa-lstm")
    recording = prepare_recording(read_ngsim(NGSIM_SAMPLE), checkpoint.layout)
    metrics = evaluate_predictions(predict_rows(checkpoint, recording), recording.labels)
    assert metrics["labels"] == list(INTENT_LABELS)
    assert sum(sum(row) for row in metrics["counts"]) > 1000
