from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from predictors.calibration import Calibration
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


def test_predicting_from_the_recent_rows_equals_predicting_from_whole_histories(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import predictors.intent as intent

    lanes = LaneLayout.uniform(3, 3.7)
    sa, _ = tiny_checkpoint("sa-lstm", epochs=1)
    dsa, _ = tiny_checkpoint("dsa-dlc", history=8, epochs=1)
    rng = np.random.default_rng(3)

    def noisy(track: Track) -> Track:  # slopes of noisy rows depend on every row they span
        history = track.history.copy()
        history[:, 0] += 2.9 - history[-1, 0]  # every history ends now
        history[:, 2] += rng.normal(0.0, 0.2, len(history))
        history[:, 3] += rng.normal(0.0, 0.5, len(history))
        return Track(track.track_id, history[-1, 1:], track.covariance, history)

    tracks = [noisy(_track(10 + k, 1 + k % 3, 12.0 * k, lanes,
                           drift_mps=float(rng.choice([0, 1.2])))) for k in range(15)]
    tracks.append(noisy(_track(99, 2, 300.0, lanes, drift_mps=-1.5, rows=12)))
    ego = noisy(_track(0, 2, 90.0, lanes))
    model = LearnedIntentModel(sa, dsa, style_refresh_steps=2)  # steps 1, 3 refresh, 2 not
    recent = [model.predict(tracks, lanes, ego=ego) for _ in range(3)]
    from predictors.dataset import rows_from_tracks

    monkeypatch.setattr(intent, "_recent_rows",
                        lambda tracks, lanes, ids, window: rows_from_tracks(tracks, lanes))
    model = LearnedIntentModel(sa, dsa, style_refresh_steps=2)
    whole = [model.predict(tracks, lanes, ego=ego) for _ in range(3)]
    for got, expected in zip(recent, whole, strict=True):
        for track_id, intent_got in got.items():
            np.testing.assert_array_equal(intent_got.probabilities,
                                          expected[track_id].probabilities)
            assert intent_got.aggressiveness == expected[track_id].aggressiveness


def test_targets_are_predicted_with_every_track_as_their_neighbour() -> None:
    lanes = LaneLayout.uniform(3, 3.7)
    sa, _ = tiny_checkpoint("sa-lstm", epochs=1)
    tracks = [_track(10 + k, 1 + k % 3, 15.0 * k, lanes, drift_mps=0.6 * (k % 2))
              for k in range(9)]
    ego = _track(0, 2, 70.0, lanes)
    everyone = LearnedIntentModel(sa).predict(tracks, lanes, ego=ego)
    some = LearnedIntentModel(sa).predict(tracks, lanes, ego=ego, targets={11, 14})
    assert sorted(some) == [11, 14]
    for track_id in some:
        np.testing.assert_allclose(some[track_id].probabilities,
                                   everyone[track_id].probabilities, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"targets \[77\]"):
        LearnedIntentModel(sa).predict(tracks, lanes, ego=ego, targets={11, 77})


def test_the_checkpoint_calibration_is_applied_to_the_logits() -> None:
    lanes = LaneLayout.uniform(3, 3.7)
    sa, _ = tiny_checkpoint("sa-lstm", epochs=3)
    tracks = [_track(10 + k, 1 + k % 3, 20.0 * k, lanes, drift_mps=0.4 * (k % 2))
              for k in range(8)]
    plain = LearnedIntentModel(replace(sa, calibration=None))
    fitted = Calibration(2.0, (-1.0, 2.0, -1.0))
    calibrated = LearnedIntentModel(replace(sa, calibration=fitted))
    assert not plain.calibrated and calibrated.calibrated
    raw = plain.predict(tracks, lanes)
    out = calibrated.predict(tracks, lanes)
    for track_id, intent in out.items():
        # softmax(z / T + b) = softmax(log softmax(z) / T + b): the softmax is shift-invariant
        expected = fitted.apply(np.log(raw[track_id].probabilities))
        np.testing.assert_allclose(intent.probabilities, expected, rtol=1e-5, atol=1e-7)
        assert intent.probability("keep") > raw[track_id].probability("keep")


def _noisy_scene(count: int, seed: int) -> tuple[list[Track], LaneLayout]:
    """A 4-lane scene of ``count`` tracks with 3 s of noisy history, some changing lanes."""
    lanes = LaneLayout.uniform(4, 3.7)
    rng = np.random.default_rng(seed)
    t = np.arange(30) * 0.1
    tracks = []
    for k in range(count):
        drift = float(rng.choice([0.0, 0.0, -1.2, 1.2]))
        speed = rng.uniform(20.0, 30.0)
        d = float(lanes.lane_center_m(int(rng.integers(1, 5)))) + drift * t
        history = np.column_stack([t, rng.uniform(0, 300) + speed * t,
                                   d + rng.normal(0, 0.05, t.size),
                                   speed + rng.normal(0, 0.3, t.size), np.full(t.size, drift)])
        tracks.append(Track(k + 1, history[-1, 1:], np.eye(4) * 0.1, history))
    return tracks, lanes


@pytest.mark.parametrize(("shipped", "onnx"), [(True, True), (False, True), (True, False)])
def test_the_fast_path_gives_the_reference_probabilities_and_styles(
        shipped: bool, onnx: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The fast inference path (onnxruntime sessions; without onnxruntime FrozenSALSTM
    and the style module) against the torch modules on the same features, over calls
    that refresh the styles and calls that do not, with and without targets: within
    1e-5 everywhere."""
    from predictors.models import onnx_passes

    if not onnx:
        monkeypatch.setattr(onnx_passes, "onnx_available", lambda: False)
    elif not onnx_passes.onnx_available():
        pytest.skip("onnxruntime is not installed")
    if shipped:
        if not (DEFAULT_SA_LSTM.exists() and DEFAULT_DSA_DLC.exists()):
            pytest.skip("shipped weights predictors/weights/*.pt are absent")
        from predictors.checkpoints import load_checkpoint

        sa, dsa = load_checkpoint(DEFAULT_SA_LSTM), load_checkpoint(DEFAULT_DSA_DLC)
    else:
        sa, _ = tiny_checkpoint("sa-lstm", epochs=1)
        dsa, _ = tiny_checkpoint("dsa-dlc", history=8, epochs=1)
    tracks, lanes = _noisy_scene(40, seed=7)
    ego = tracks.pop()
    fast = LearnedIntentModel(sa, dsa, style_refresh_steps=2)
    reference = LearnedIntentModel(sa, dsa, style_refresh_steps=2, fast_path=False)
    assert fast.backend == ("onnxruntime" if onnx else "torch-frozen")
    assert reference.backend == "torch"
    for step in range(4):
        targets = None if step % 2 == 0 else {t.track_id for t in tracks[::3]}
        got = fast.predict(tracks, lanes, ego=ego, targets=targets)
        expected = reference.predict(tracks, lanes, ego=ego, targets=targets)
        assert sorted(got) == sorted(expected)
        for track_id, intent in got.items():
            np.testing.assert_allclose(intent.probabilities, expected[track_id].probabilities,
                                       rtol=0.0, atol=1e-5)
            assert intent.aggressiveness == pytest.approx(expected[track_id].aggressiveness,
                                                          rel=0.0, abs=1e-5)


def test_the_int8_model_gives_nearly_the_float32_intents_and_the_same_styles() -> None:
    """precision="int8" changes the SA-LSTM's arithmetic only: the shipped model's
    probabilities on a scene stay within a few hundredths of float32's, the most likely
    intent agrees, and the styles (DSA-DLC, float32 in both) are the same."""
    from predictors.models import onnx_passes

    if not onnx_passes.onnx_available():
        pytest.skip("onnxruntime is not installed")
    if not (DEFAULT_SA_LSTM.exists() and DEFAULT_DSA_DLC.exists()):
        pytest.skip("shipped weights predictors/weights/*.pt are absent")
    from predictors.checkpoints import load_checkpoint

    sa, dsa = load_checkpoint(DEFAULT_SA_LSTM), load_checkpoint(DEFAULT_DSA_DLC)
    tracks, lanes = _noisy_scene(40, seed=7)
    ego = tracks.pop()
    exact = LearnedIntentModel(sa, dsa).predict(tracks, lanes, ego=ego)
    quantised = LearnedIntentModel(sa, dsa, precision="int8").predict(tracks, lanes, ego=ego)
    got = np.array([quantised[i].probabilities for i in sorted(exact)])
    expected = np.array([exact[i].probabilities for i in sorted(exact)])
    assert 1e-7 < np.abs(got - expected).max() < 0.05
    assert (got.argmax(axis=1) == expected.argmax(axis=1)).all()
    assert [quantised[i].aggressiveness for i in sorted(exact)] == [
        exact[i].aggressiveness for i in sorted(exact)]


def test_an_unknown_or_impossible_precision_is_refused_by_name() -> None:
    sa, _ = tiny_checkpoint("sa-lstm", epochs=1)
    with pytest.raises(ValueError, match="unknown intent model precision 'fp16'"):
        LearnedIntentModel(sa, precision="fp16")
    with pytest.raises(ValueError, match="fast path only"):
        LearnedIntentModel(sa, precision="int8", fast_path=False)
    ffnn, _ = tiny_checkpoint("ffnn", epochs=1)
    with pytest.raises(ValueError, match="needs an SA-LSTM checkpoint, got 'ffnn'"):
        LearnedIntentModel(ffnn, precision="int8")


@pytest.mark.parametrize("precision", ["float32", "int8"])
def test_a_model_on_the_fast_path_pickles_and_predicts_the_same(precision: str) -> None:
    """Its onnxruntime sessions are rebuilt from their graphs (a model sent to a worker)."""
    import pickle

    from predictors.models import onnx_passes

    if precision == "int8" and not onnx_passes.onnx_available():
        pytest.skip("the int8 LSTM needs onnxruntime, which is not installed")
    sa, _ = tiny_checkpoint("sa-lstm", epochs=1)
    dsa, _ = tiny_checkpoint("dsa-dlc", history=8, epochs=1)
    tracks, lanes = _noisy_scene(10, seed=2)
    model = LearnedIntentModel(sa, dsa, precision=precision)
    copy = pickle.loads(pickle.dumps(model))
    assert copy.backend == model.backend and copy.precision == precision
    got, expected = copy.predict(tracks, lanes), model.predict(tracks, lanes)
    for track_id, intent in expected.items():
        np.testing.assert_array_equal(got[track_id].probabilities, intent.probabilities)
        assert got[track_id].aggressiveness == intent.aggressiveness
