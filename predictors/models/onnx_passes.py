"""Inference copies of the trained intent models as onnxruntime sessions.

The planner asks the intent models about a scene every 0.1 s, a batch of some 16
to 50 windows. At that size a torch forward pass is mostly the fixed cost of its
operations (a few microseconds each, some 45 for the SA-LSTM's six steps, and
conv1d's set-up for DSA-DLC's style CNN), not arithmetic. Each copy here is one
ONNX graph built in memory from the module's weights and run in one call on one
thread. Training, checkpoints (torch.load(weights_only=True)) and the reference
path stay torch; tests/predictors/test_models.py holds each copy to its module
within 1e-5.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from torch import nn

from predictors.intent import SA_LSTM_PRECISIONS

if TYPE_CHECKING:
    from predictors.models.dsa_dlc import DSADLC
    from predictors.models.sa_lstm import FrozenSALSTM

ONNX_IR_VERSION = 9  # onnxruntime 1.31 reads IR versions up to 13; 9 goes with opset 17
ONNX_OPSET = 17


def onnx_available() -> bool:
    """Whether onnxruntime and onnx import (requirements.txt pins both)."""
    import importlib.util

    return all(importlib.util.find_spec(name) is not None for name in ("onnxruntime", "onnx"))


class OnnxPass:
    """One onnxruntime session on one thread: float32 input ``x`` -> the first output."""

    def __init__(self, model_bytes: bytes) -> None:
        import onnxruntime as ort

        self._model_bytes = model_bytes
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3  # errors only
        self._session = ort.InferenceSession(model_bytes, options,
                                             providers=["CPUExecutionProvider"])

    def __reduce__(self) -> tuple[type, tuple[bytes]]:
        # A session does not pickle; the graph does (a model sent to another process).
        return (OnnxPass, (self._model_bytes,))

    def run(self, x: np.ndarray) -> np.ndarray:
        out: np.ndarray = self._session.run(
            None, {"x": np.ascontiguousarray(x, dtype=np.float32)})[0]
        return out


def _model_bytes(name: str, nodes: list, x_shape: list, out_shape: list,
                 weights: dict[str, np.ndarray], domains: dict[str, int] | None = None
                 ) -> bytes:
    """The serialised graph; ``domains``: opsets beyond ONNX's own (name -> version),
    for onnxruntime's contrib operators."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    initialisers = [numpy_helper.from_array(np.ascontiguousarray(
        value if value.dtype in (np.int64, np.int8) else value.astype(np.float32)), key)
        for key, value in weights.items()]
    graph = helper.make_graph(
        nodes, name, [helper.make_tensor_value_info("x", TensorProto.FLOAT, x_shape)],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, out_shape)], initialisers)
    opsets = [helper.make_opsetid("", ONNX_OPSET)] + [
        helper.make_opsetid(domain, version) for domain, version in (domains or {}).items()]
    model = helper.make_model(graph, opset_imports=opsets, ir_version=ONNX_IR_VERSION)
    onnx.checker.check_model(model)
    return model.SerializeToString()


class OnnxSALSTM:
    """:class:`~predictors.models.sa_lstm.FrozenSALSTM`'s folded weights as one
    session: the embedding, ONNX's fused LSTM operator and the head. Logits equal
    FrozenSALSTM's to float32 round-off.

    precision "int8": the LSTM as onnxruntime's DynamicQuantizeLSTM (com.microsoft),
    its input and recurrent weights quantised symmetrically per gate row to
    -WEIGHT_LEVELS..WEIGHT_LEVELS; onnxruntime quantises the inputs and the hidden state
    of each call per tensor (a scale from the whole batch). About twice as fast at a
    scene's batch; on real rows the calibrated probabilities move by up to 0.02. The
    embedding stays float32: it reads the raw features, whose ranges differ by orders of
    magnitude (quantised too, the top class of 6-12 % of real windows flips).
    """

    def __init__(self, frozen: FrozenSALSTM, precision: str = "float32") -> None:
        from onnx import helper

        if precision not in SA_LSTM_PRECISIONS:
            raise ValueError(f"unknown SA-LSTM precision {precision!r}; choose one of "
                             f"{', '.join(SA_LSTM_PRECISIONS)}")
        self.precision = precision
        self.n_features = frozen.n_features
        hidden = frozen.hidden
        # FrozenSALSTM keeps (in, 4 hidden) matrices in gate order (i, f, o, g); ONNX's
        # LSTM wants (4 hidden, in) in order (i, o, f, c) and time-major input
        # (onnxruntime has no batch-major kernel).
        i, f, o, g = (slice(k * hidden, (k + 1) * hidden) for k in range(4))

        def iofc(w: np.ndarray) -> np.ndarray:
            return np.concatenate([w[..., i], w[..., o], w[..., f], w[..., g]], axis=-1)

        input_weight = iofc(frozen._ih.numpy())  # (in, 4 hidden)
        recurrent_weight = iofc(frozen._hh.numpy())
        lstm_weights: dict[str, np.ndarray] = {}
        if precision == "float32":
            lstm_weights = {"W": input_weight.T[None], "R": recurrent_weight.T[None]}
            lstm = helper.make_node("LSTM", ["embedded", "W", "R", "B"], ["", "h_last"],
                                    hidden_size=hidden)
            domains = {}
        else:
            # DynamicQuantizeLSTM takes (directions, in, 4 hidden) integer weights and a
            # scale and zero point per gate row
            for name, w in (("W", input_weight), ("R", recurrent_weight)):
                quantised, scale = _symmetric_int8(w)
                lstm_weights.update({
                    f"{name}_quantised": quantised[None], f"{name}_scale": scale[None],
                    f"{name}_zero_point": np.zeros((1, w.shape[1]), dtype=np.int8)})
            lstm = helper.make_node(
                "DynamicQuantizeLSTM",
                ["embedded", "W_quantised", "R_quantised", "B", "", "", "", "", "W_scale",
                 "W_zero_point", "R_scale", "R_zero_point"], ["", "h_last"],
                hidden_size=hidden, domain="com.microsoft")
            domains = {"com.microsoft": 1}
        weights = {
            "embedding_weight": frozen._embedding_weight.numpy(),
            "embedding_bias": frozen._embedding_bias.numpy(),
            **lstm_weights,
            # ONNX adds an input and a recurrent bias; FrozenSALSTM holds their sum.
            "B": np.concatenate([iofc(frozen._gate_bias.numpy()), np.zeros(4 * hidden)])[None],
            "head_weight": frozen._head_weight.numpy(),
            "head_bias": frozen._head_bias.numpy(),
            "axis0": np.array([0], dtype=np.int64),
        }
        nodes = [
            helper.make_node("Transpose", ["x"], ["x_time_major"], perm=[1, 0, 2]),
            helper.make_node("MatMul", ["x_time_major", "embedding_weight"], ["projected"]),
            helper.make_node("Add", ["projected", "embedding_bias"], ["pre_embedded"]),
            helper.make_node("Relu", ["pre_embedded"], ["embedded"]),
            lstm,
            helper.make_node("Squeeze", ["h_last", "axis0"], ["h"]),
            helper.make_node("Gemm", ["h", "head_weight", "head_bias"], ["out"]),
        ]
        self._pass = OnnxPass(_model_bytes("sa_lstm", nodes, ["batch", "history",
                                                               frozen.n_features],
                                           ["batch", 3], weights, domains))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x: (batch, history, n_features) raw float32 features -> (batch, 3) float32 logits."""
        return self._pass.run(x[..., : self.n_features])


WEIGHT_LEVELS = 63
"""The int8 weights use -63..63 (onnxruntime's reduce_range): a CPU without VNNI sums
pairs of u8 activation x s8 weight products in int16, which a full-range weight (127 x
255 x 2) overflows and saturates; at 63 every x86 kernel (AVX2, AVX-512 VNNI, AMX) gives
the same integers. Costs a little accuracy (BENCHMARKS.md, session 11)."""


def _symmetric_int8(weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(in, out) float weights -> (in, out) int8 and (out,) float32 scales, per output
    column: w ~ q * scale, scale = max |w| / WEIGHT_LEVELS (1 for an all-zero column)."""
    w = np.asarray(weight, dtype=np.float32)
    peak = np.abs(w).max(axis=0)
    scale = np.where(peak > 0, peak / np.float32(WEIGHT_LEVELS), np.float32(1.0)
                     ).astype(np.float32)
    quantised = np.clip(np.rint(w / scale), -WEIGHT_LEVELS, WEIGHT_LEVELS).astype(np.int8)
    return quantised, scale


class OnnxStyleHead:
    """A trained DSA-DLC's driving-style path (:meth:`DSADLC.style_of_own_dop`:
    own-DOP CNN, F_DS, sigmoid) as one session, the own-DOP normalisation
    (x - mean) / std first, in float32 as Normalisation.apply computes it.

    model: the DSADLC module; mean, std: (n_own,) the own-DOP columns' normalisation.
    """

    def __init__(self, model: DSADLC, mean: np.ndarray, std: np.ndarray) -> None:
        from onnx import helper

        cnn = list(model.own_cnn)
        kinds = [type(layer) for layer in cnn]
        if kinds != [nn.Conv1d, nn.ReLU, nn.Conv1d, nn.ReLU, nn.AdaptiveMaxPool1d, nn.Flatten,
                     nn.Linear, nn.ReLU]:
            raise ValueError(f"OnnxStyleHead needs DSA-DLC's own-DOP CNN, got layers {kinds}")
        convs = [cnn[0], cnn[2]]
        for conv in convs:
            if not isinstance(conv, nn.Conv1d) or (conv.kernel_size, conv.stride, conv.dilation,
                                                   conv.groups) != ((3,), (1,), (1,), 1):
                raise ValueError("OnnxStyleHead needs 3-wide, stride-1 convolutions")
        n_own = model.sizes[1]
        if np.shape(mean) != (n_own,) or np.shape(std) != (n_own,):
            raise ValueError(f"OnnxStyleHead: normalisation of {np.shape(mean)} features, the "
                             f"style CNN reads {n_own}")
        self.n_own = n_own

        def array(layer: nn.Module, name: str) -> np.ndarray:
            return layer.get_parameter(name).detach().numpy()

        code = cnn[6]
        weights = {
            "mean": np.asarray(mean, dtype=np.float32),
            "std": np.asarray(std, dtype=np.float32),
            "conv1_weight": array(convs[0], "weight"), "conv1_bias": array(convs[0], "bias"),
            "conv2_weight": array(convs[1], "weight"), "conv2_bias": array(convs[1], "bias"),
            "code_weight": array(code, "weight"), "code_bias": array(code, "bias"),
            "style_weight": array(model.style_head, "weight"),
            "style_bias": array(model.style_head, "bias"),
            "axis1": np.array([1], dtype=np.int64),
        }
        pads = [[int(conv.padding[0])] * 2 for conv in convs]  # type: ignore[index]
        nodes = [
            helper.make_node("Sub", ["x", "mean"], ["centred"]),
            helper.make_node("Div", ["centred", "std"], ["normalised"]),
            helper.make_node("Transpose", ["normalised"], ["channels"], perm=[0, 2, 1]),
            helper.make_node("Conv", ["channels", "conv1_weight", "conv1_bias"], ["conv1"],
                             kernel_shape=[3], pads=pads[0]),
            helper.make_node("Relu", ["conv1"], ["act1"]),
            helper.make_node("Conv", ["act1", "conv2_weight", "conv2_bias"], ["conv2"],
                             kernel_shape=[3], pads=pads[1]),
            helper.make_node("Relu", ["conv2"], ["act2"]),
            helper.make_node("ReduceMax", ["act2"], ["pooled"], axes=[2], keepdims=0),
            helper.make_node("Gemm", ["pooled", "code_weight", "code_bias"], ["pre_code"],
                             transB=1),
            helper.make_node("Relu", ["pre_code"], ["code"]),
            helper.make_node("Gemm", ["code", "style_weight", "style_bias"], ["logit"],
                             transB=1),
            helper.make_node("Sigmoid", ["logit"], ["style"]),
            helper.make_node("Squeeze", ["style", "axis1"], ["out"]),
        ]
        self._pass = OnnxPass(_model_bytes("dsa_dlc_style", nodes, ["batch", "history", n_own],
                                           ["batch"], weights))

    def __call__(self, own: np.ndarray) -> np.ndarray:
        """own: (batch, history, n_own) raw float32 own-DOP features -> (batch,) styles."""
        return self._pass.run(own)
