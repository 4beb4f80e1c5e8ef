"""The intent models: SA-LSTM, its ablation and baselines (Table I) and DSA-DLC.

:func:`build_model` makes any of them from a plain config dict (the form a
checkpoint stores).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from predictors.models.baselines import FeedForward, LogisticRegression
from predictors.models.dsa_dlc import DSADLC
from predictors.models.sa_lstm import SALSTM

MODEL_KINDS: tuple[str, ...] = ("sa-lstm", "lstm", "ffnn", "logreg", "dsa-dlc")
"""``--model`` choices: SA-LSTM, LSTM without neighbours, feed-forward,
logistic regression, DSA-DLC."""
DROPOUT_MODELS: tuple[str, ...] = ("sa-lstm", "lstm", "ffnn")
"""The models :func:`build_model` gives a ``dropout``."""
LSTM_MODELS: tuple[str, ...] = ("sa-lstm", "lstm")
"""The models with an LSTM (``lstm_forget_bias``)."""


def build_model(kind: str, history: int, group_sizes: dict[str, int], dropout: float = 0.0,
                lstm_forget_bias: float | None = None) -> nn.Module:
    """A freshly initialised model; ``group_sizes`` maps layout group -> width.

    ``dropout`` (LSTMs: embeddings and last hidden state; feed-forward: hidden
    layers; logistic regression and DSA-DLC: none) and ``lstm_forget_bias``
    (LSTMs only) are training options that add no parameters."""
    if kind in ("sa-lstm", "lstm"):
        return SALSTM(group_sizes["ego"], group_sizes["neighbour"],
                      use_neighbours=kind == "sa-lstm", dropout=dropout,
                      forget_bias=lstm_forget_bias)
    total = sum(group_sizes.values())
    if kind == "ffnn":
        return FeedForward(history, total, dropout=dropout)
    if kind == "logreg":
        return LogisticRegression(history, total)
    if kind == "dsa-dlc":
        return DSADLC(group_sizes["factors"], group_sizes["own_dop"],
                      group_sizes["neighbour_dop"])
    raise ValueError(f"unknown model {kind!r}; known: {list(MODEL_KINDS)}")


def logits_of(model: nn.Module, x: Any) -> Any:
    """Decision logits of any model (DSA-DLC also returns its style estimate)."""
    out = model(x)
    return out[0] if isinstance(out, tuple) else out
