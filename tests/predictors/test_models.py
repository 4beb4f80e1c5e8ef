from __future__ import annotations

import numpy as np
import pytest
import torch

from predictors.checkpoints import group_sizes
from predictors.dataset import get_layout
from predictors.models import MODEL_KINDS, build_model
from predictors.training import TrainSettings, train_model
from tests.predictors._intent_fixtures import tiny_checkpoint, tiny_recording


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_every_model_maps_a_batch_to_three_logits(kind: str) -> None:
    layout = get_layout("dsa_dlc" if kind == "dsa-dlc" else "lane_relative")
    torch.manual_seed(0)
    model = build_model(kind, 9, group_sizes(layout))
    out = model(torch.randn(7, 9, len(layout.features)))
    logits = out[0] if isinstance(out, tuple) else out
    assert logits.shape == (7, 3)
    if kind == "dsa-dlc":
        style = out[1]
        assert style.shape == (7,)
        assert bool(((style >= 0) & (style <= 1)).all())


def test_a_tiny_training_run_lowers_the_loss() -> None:
    _, log = tiny_checkpoint("sa-lstm", epochs=4)
    losses = [e["train_loss"] for e in log["epochs"]]
    assert losses[-1] < losses[0] - 0.05
    assert log["epochs"][-1]["val_macro_f1"] > 0.5  # three balanced classes: chance is 1/3


def test_dsa_dlc_trains_decision_and_style() -> None:
    checkpoint, log = tiny_checkpoint("dsa-dlc", history=8, epochs=3)
    losses = [e["train_loss"] for e in log["epochs"]]
    assert losses[-1] < losses[0]
    assert checkpoint.kind == "dsa-dlc"


def test_same_seed_gives_the_same_weights() -> None:
    recording = tiny_recording()
    settings = TrainSettings(model="ffnn", history=6, epochs=2, seed=5,
                             max_segments_per_class=200, batch_size=64)
    a, _ = train_model([recording], settings)
    b, _ = train_model([recording], settings)
    for (name, pa), (_, pb) in zip(a.model.state_dict().items(), b.model.state_dict().items(),
                                   strict=True):
        assert torch.equal(pa, pb), name
    c, _ = train_model([recording], TrainSettings(**{**settings.__dict__, "seed": 6}))
    assert not torch.equal(next(iter(a.model.state_dict().values())),
                           next(iter(c.model.state_dict().values())))
    np.testing.assert_array_equal(a.normalisation.mean, b.normalisation.mean)


def test_training_settings_reject_unknown_keys() -> None:
    with pytest.raises(ValueError, match=r"training: unknown key\(s\) \[.epochz.\]"):
        TrainSettings.from_dict({"epochz": 3})
    with pytest.raises(ValueError, match="unknown model"):
        TrainSettings(model="transformer")


def test_dsa_dlc_style_alone_equals_the_full_forward_style() -> None:
    layout = get_layout("dsa_dlc")
    torch.manual_seed(1)
    model = build_model("dsa-dlc", 10, group_sizes(layout))
    x = torch.randn(5, 10, len(layout.features))
    with torch.no_grad():
        torch.testing.assert_close(model.style(x), model(x)[1])


def test_the_paper_exact_layout_trains_too() -> None:
    from predictors.data.synthetic import synthetic_traffic
    from predictors.training import prepare_recording

    trajectories, _ = synthetic_traffic(40, 100, lane_change_share=0.6, seed=4)
    recording = prepare_recording(trajectories, get_layout("paper"))
    settings = TrainSettings(model="sa-lstm", history=6, epochs=1, layout="paper",
                             max_segments_per_class=100, batch_size=64)
    checkpoint, _ = train_model([recording], settings)
    assert checkpoint.layout.name == "paper"
    assert checkpoint.layout.features[3] == "longitudinal_position_m"


def test_noise_augmentation_changes_features_not_labels() -> None:
    from predictors.data.synthetic import synthetic_traffic
    from predictors.training import prepare_recording

    trajectories, _ = synthetic_traffic(20, 80, seed=5)
    layout = get_layout("lane_relative")
    clean = prepare_recording(trajectories, layout)
    noisy = prepare_recording(trajectories, layout, max_position_noise_m=0.5, seed=1)
    np.testing.assert_array_equal(clean.labels.label, noisy.labels.label)
    offset = layout.features.index("lateral_offset_lanes")
    spread = np.std(noisy.matrix[:, offset] - clean.matrix[:, offset])
    assert 0.02 < spread < 0.2  # up to 0.5 m on 3.66 m lanes, per-vehicle std U(0, 0.5)


def _random_sa_lstm(kind: str, seed: int
                    ) -> tuple[torch.nn.Module, np.ndarray, np.ndarray, np.random.Generator]:
    """An untrained history-6 model of ``kind`` on the lane_relative layout, a random
    normalisation (mean, std) of its features, and the generator that drew it."""
    layout = get_layout("lane_relative")
    torch.manual_seed(seed)
    model = build_model(kind, 6, group_sizes(layout)).eval()
    rng = np.random.default_rng(seed)
    n = len(layout.features)
    mean = rng.normal(0.0, 20.0, n).astype(np.float32)
    std = rng.uniform(0.1, 10.0, n).astype(np.float32)
    return model, mean, std, rng


@pytest.mark.parametrize("kind", ["sa-lstm", "lstm"])
def test_frozen_sa_lstm_on_raw_features_equals_the_module_on_normalised_ones(kind: str) -> None:
    from predictors.models.sa_lstm import FrozenSALSTM

    model, mean, std, rng = _random_sa_lstm(kind, seed=0)
    n = mean.size
    raw = (mean + std * rng.standard_normal((50, 6, n))).astype(np.float32)
    with torch.inference_mode():
        expected = model(torch.from_numpy((raw - mean) / std))
    got = FrozenSALSTM(model, mean, std)(torch.from_numpy(raw))
    assert got.shape == (50, 3)
    torch.testing.assert_close(got, expected, rtol=0.0, atol=1e-5)
    with pytest.raises(ValueError, match="normalisation of 3 features"):
        FrozenSALSTM(model, mean[:3], std[:3])


@pytest.mark.parametrize("kind", ["sa-lstm", "lstm"])
def test_onnx_sa_lstm_on_raw_features_equals_the_module_on_normalised_ones(kind: str) -> None:
    """The planner's fast path must not drift from torch's module: random weights and
    inputs, the batch sizes a planner and the benchmark use, one window of one step."""
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    from predictors.models.onnx_passes import OnnxSALSTM
    from predictors.models.sa_lstm import FrozenSALSTM

    model, mean, std, rng = _random_sa_lstm(kind, seed=1)
    n = mean.size
    fast = OnnxSALSTM(FrozenSALSTM(model, mean, std))
    for batch, steps in ((1, 6), (16, 6), (50, 6), (7, 20), (3, 1)):
        raw = (mean + std * rng.standard_normal((batch, steps, n))).astype(np.float32)
        with torch.inference_mode():
            expected = model(torch.from_numpy((raw - mean) / std)).numpy()
        got = fast(raw)
        assert got.shape == (batch, 3)
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-5)
    # Ten times the trained weights' scale: gates saturate, the sums still agree.
    with torch.no_grad():
        for parameter in model.lstm.parameters():
            parameter.mul_(10.0)
    fast = OnnxSALSTM(FrozenSALSTM(model, mean, std))
    raw = (mean + std * rng.standard_normal((20, 6, n))).astype(np.float32)
    with torch.inference_mode():
        expected = model(torch.from_numpy((raw - mean) / std)).numpy()
    np.testing.assert_allclose(fast(raw), expected, rtol=0.0, atol=1e-5)


def test_onnx_style_head_on_raw_own_dop_equals_the_module_on_normalised_ones() -> None:
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    from predictors.models.dsa_dlc import DSADLC
    from predictors.models.onnx_passes import OnnxStyleHead

    torch.manual_seed(3)
    model = DSADLC(10, 6, 24).eval()
    rng = np.random.default_rng(3)
    mean = rng.normal(0.0, 5.0, 6).astype(np.float32)
    std = rng.uniform(0.2, 4.0, 6).astype(np.float32)
    fast = OnnxStyleHead(model, mean, std)
    for batch, steps in ((1, 20), (49, 20), (5, 8), (2, 1)):
        raw = (mean + std * rng.standard_normal((batch, steps, 6))).astype(np.float32)
        with torch.inference_mode():
            expected = model.style_of_own_dop(torch.from_numpy((raw - mean) / std)).numpy()
        got = fast(raw)
        assert got.shape == (batch,)
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-5)
    with pytest.raises(ValueError, match="normalisation of"):
        OnnxStyleHead(model, mean[:3], std[:3])


def test_the_forget_gate_bias_option_sets_only_the_forget_gate() -> None:
    layout = get_layout("lane_relative")
    torch.manual_seed(2)
    model = build_model("lstm", 9, group_sizes(layout), lstm_forget_bias=1.0)
    lstm = model.lstm
    hidden = lstm.hidden_size
    total = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach()
    torch.testing.assert_close(total[hidden:2 * hidden], torch.ones(hidden))
    assert float(total[:hidden].abs().max()) < 1.0  # input gate: PyTorch's U(-k, k) init


@pytest.mark.parametrize("kind", ["sa-lstm", "ffnn"])
def test_dropout_acts_only_while_training_and_adds_no_parameters(kind: str) -> None:
    layout = get_layout("lane_relative")
    torch.manual_seed(3)
    plain = build_model(kind, 6, group_sizes(layout))
    dropped = build_model(kind, 6, group_sizes(layout), dropout=0.5)
    dropped.load_state_dict(plain.state_dict())  # same parameter names and shapes
    x = torch.randn(4, 6, len(layout.features))
    plain.eval()
    dropped.eval()
    with torch.no_grad():
        torch.testing.assert_close(dropped(x), plain(x))
        dropped.train()
        assert not torch.allclose(dropped(x), plain(x))


def test_regularised_training_runs_and_rejects_bad_values() -> None:
    settings = TrainSettings(model="ffnn", history=6, epochs=2, seed=5, dropout=0.2,
                             weight_decay=1e-4, grad_clip_norm=1.0,
                             max_segments_per_class=200, batch_size=64)
    _, log = train_model([tiny_recording()], settings)
    assert log["settings"]["dropout"] == 0.2
    with pytest.raises(ValueError, match="dropout"):
        TrainSettings(dropout=1.0)
    with pytest.raises(ValueError, match="grad_clip_norm"):
        TrainSettings(grad_clip_norm=-1.0)


def test_an_option_the_model_has_no_place_for_is_refused() -> None:
    with pytest.raises(ValueError, match="dropout does not apply to logreg"):
        TrainSettings(model="logreg", dropout=0.2)
    with pytest.raises(ValueError, match="dropout does not apply to dsa-dlc"):
        TrainSettings(model="dsa-dlc", dropout=0.2)
    with pytest.raises(ValueError, match="lstm_forget_bias does not apply to ffnn"):
        TrainSettings(model="ffnn", lstm_forget_bias=1.0)
    TrainSettings(model="lstm", dropout=0.2, lstm_forget_bias=1.0)  # both apply


def test_reproduce_hands_each_model_only_the_options_it_has() -> None:
    import argparse

    from sims.commands.predictors import _regularisation

    args = argparse.Namespace(dropout=0.3, weight_decay=1e-4, grad_clip=1.0, forget_bias=1.0)
    for model in ("sa-lstm", "lstm", "ffnn", "logreg", "dsa-dlc"):
        TrainSettings(model=model, **_regularisation(args, model))  # accepted
    assert "dropout" not in _regularisation(args, "logreg")
    assert _regularisation(args, "ffnn")["dropout"] == 0.3
    assert _regularisation(args)["lstm_forget_bias"] == 1.0  # train: all, checked by TrainSettings


def test_the_int8_sa_lstm_is_quantised_and_stays_near_the_float32_pass() -> None:
    """The int8 copy runs onnxruntime's integer LSTM (not a float path under another
    name): its logits differ from float32's, by no more than quantisation noise on the
    scales a trained model sees, and the top class agrees on nearly every window."""
    pytest.importorskip("onnxruntime", reason="onnxruntime is not installed")
    import onnx

    from predictors.models.onnx_passes import OnnxSALSTM
    from predictors.models.sa_lstm import FrozenSALSTM

    model, mean, std, rng = _random_sa_lstm("sa-lstm", seed=4)
    frozen = FrozenSALSTM(model, mean, std)
    exact, quantised = OnnxSALSTM(frozen), OnnxSALSTM(frozen, "int8")
    graph = onnx.load_from_string(quantised._pass._model_bytes).graph
    assert "DynamicQuantizeLSTM" in [node.op_type for node in graph.node]
    assert quantised.precision == "int8" and exact.precision == "float32"
    raw = (mean + std * rng.standard_normal((200, 6, mean.size))).astype(np.float32)
    a, b = exact(raw), quantised(raw)
    difference = np.abs(a - b)
    assert difference.max() > 1e-6  # really quantised
    assert difference.max() < 0.05 * np.abs(a).max() + 0.05
    assert (a.argmax(axis=1) == b.argmax(axis=1)).mean() >= 0.95
    with pytest.raises(ValueError, match="unknown SA-LSTM precision 'int4'"):
        OnnxSALSTM(frozen, "int4")


def test_symmetric_int8_weights_round_to_within_half_a_step() -> None:
    from predictors.models.onnx_passes import WEIGHT_LEVELS, _symmetric_int8

    rng = np.random.default_rng(5)
    w = rng.normal(0.0, 0.3, (64, 40)).astype(np.float32)
    w[:, 7] = 0.0  # an all-zero column gets scale 1, not a division by zero
    q, scale = _symmetric_int8(w)
    assert q.dtype == np.int8 and scale.shape == (40,)
    assert np.all(np.abs(q.astype(np.float32) * scale - w) <= scale / 2 + 1e-7)
    peaks = np.abs(q).max(axis=0)
    assert peaks[7] == 0 and scale[7] == 1.0
    # each column uses its whole range, and no more: 63 x 255 x 2 fits an int16 pair sum
    assert WEIGHT_LEVELS == 63 and np.all(np.delete(peaks, 7) == WEIGHT_LEVELS)
