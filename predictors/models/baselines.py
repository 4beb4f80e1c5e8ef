"""The paper's comparison models on the same features (Table I): a
feed-forward network and logistic regression over the flattened history
(the LSTM without neighbour features is :class:`~predictors.models.sa_lstm.SALSTM`
with ``use_neighbours=False``)."""

from __future__ import annotations

import torch
from torch import nn


class FeedForward(nn.Module):
    """x: (batch, history, n_features) -> (batch, 3) logits; ``dropout`` after
    each hidden layer while training (no parameters: checkpoints load either way)."""

    def __init__(self, history: int, n_features: int, hidden: tuple[int, ...] = (256, 128),
                 dropout: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        self.dropout = dropout
        layers: list[nn.Module] = [nn.Flatten()]
        width = history * n_features
        for size in hidden:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        layers.append(nn.Linear(width, 3))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.net:
            x = layer(x)
            if isinstance(layer, nn.ReLU) and self.dropout > 0:
                x = nn.functional.dropout(x, self.dropout, self.training)
        return x


class LogisticRegression(nn.Module):
    """Multinomial logistic regression: one linear layer on the flattened history."""

    def __init__(self, history: int, n_features: int) -> None:
        super().__init__()
        self.linear = nn.Linear(history * n_features, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1))
