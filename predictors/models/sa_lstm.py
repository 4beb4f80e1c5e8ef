"""SA-LSTM (paper section III.B): the situation-aware LSTM intent classifier.

Ego features and neighbour features are embedded separately (64 each), the
concatenated embeddings run through an LSTM (hidden 128) over the segment's
history, and a linear layer on its last hidden state gives the logits of
(left, keep, right). With ``use_neighbours=False`` it is the paper's "LSTM
without adjacent feature inputs" baseline.

Training-only options (none changes the parameters, so any checkpoint loads
into a model built without them): ``dropout`` on the embeddings and on the
last hidden state; ``forget_bias`` sets the forget-gate bias at initialisation
(None keeps PyTorch's uniform initialisation).
"""

from __future__ import annotations

import torch
from torch import nn


class SALSTM(nn.Module):
    """x: (batch, history, n_ego + n_neighbour) normalised features, ego columns
    first; returns (batch, 3) logits."""

    def __init__(self, n_ego: int, n_neighbour: int, embedding: int = 64, hidden: int = 128,
                 use_neighbours: bool = True, dropout: float = 0.0,
                 forget_bias: float | None = None) -> None:
        super().__init__()
        if n_ego < 1:
            raise ValueError(f"SA-LSTM needs at least one ego feature, got {n_ego}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        if use_neighbours and n_neighbour < 1:
            raise ValueError("SA-LSTM with neighbours needs at least one neighbour feature")
        self.n_ego = n_ego
        self.n_neighbour = n_neighbour
        self.use_neighbours = use_neighbours
        self.ego_embedding = nn.Sequential(nn.Linear(n_ego, embedding), nn.ReLU())
        width = embedding
        if use_neighbours:
            self.neighbour_embedding = nn.Sequential(nn.Linear(n_neighbour, embedding), nn.ReLU())
            width += embedding
        self.lstm = nn.LSTM(width, hidden, batch_first=True)
        if forget_bias is not None:
            # Gate order i, f, g, o; the two biases add, so all of it goes on bias_ih.
            biases = dict(self.lstm.named_parameters())
            with torch.no_grad():
                biases["bias_ih_l0"][hidden:2 * hidden] = forget_bias
                biases["bias_hh_l0"][hidden:2 * hidden] = 0.0
        # Built only when asked for: the default path draws no extra random numbers,
        # so the same seed still gives the shipped weights.
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.head = nn.Linear(hidden, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = [self.ego_embedding(x[..., : self.n_ego])]
        if self.use_neighbours:
            neighbours = x[..., self.n_ego: self.n_ego + self.n_neighbour]
            parts.append(self.neighbour_embedding(neighbours))
        _, (h, _) = self.lstm(self.dropout(torch.cat(parts, dim=-1)))
        return self.head(self.dropout(h[-1]))


class InferenceSALSTM:
    """The forward pass of a trained :class:`SALSTM` without the per-call Python
    overhead of ``nn.Module`` and of ``nn.LSTM``'s argument checks: the same
    kernels on the same parameters in the same order, so bitwise the same logits
    (the planner's chance constraints and solver react to differences far below
    float32 round-off, so the intent model must not move even by one ulp).

    Takes normalised x: (batch, history, n_ego + n_neighbour) float32; returns
    (batch, 3) logits of the model in eval mode (dropout off). Holds the model's
    parameters, not copies.
    """

    def __init__(self, model: SALSTM) -> None:
        lstm = model.lstm
        if lstm.num_layers != 1 or lstm.bidirectional or lstm.proj_size or not lstm.batch_first:
            raise ValueError("InferenceSALSTM needs a one-layer, one-direction, batch-first LSTM")
        self.n_ego = model.n_ego
        self.n_neighbour = model.n_neighbour if model.use_neighbours else 0
        self.hidden = lstm.hidden_size
        self._ego = (_param(model.ego_embedding[0], "weight"),
                     _param(model.ego_embedding[0], "bias"))
        self._neighbour = ((_param(model.neighbour_embedding[0], "weight"),
                            _param(model.neighbour_embedding[0], "bias"))
                           if model.use_neighbours else None)
        self._lstm_weights = [_param(lstm, name) for name in
                              ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")]
        self._head = (_param(model.head, "weight"), _param(model.head, "bias"))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        linear = nn.functional.linear
        with torch.inference_mode():
            parts = [torch.relu(linear(x[..., : self.n_ego], *self._ego))]
            if self._neighbour is not None:
                parts.append(torch.relu(linear(
                    x[..., self.n_ego: self.n_ego + self.n_neighbour], *self._neighbour)))
            zeros = torch.zeros(1, x.shape[0], self.hidden, dtype=x.dtype)
            # nn.LSTM.forward's call: (input, hx, weights, bias, layers, dropout, train,
            # bidirectional, batch_first) -> (output, h, c).
            _, h, _ = torch.lstm(torch.cat(parts, dim=-1), (zeros, zeros), self._lstm_weights,
                                 True, 1, 0.0, False, False, True)
            return linear(h[-1], *self._head)


def _param(module: nn.Module, name: str) -> torch.Tensor:
    return module.get_parameter(name).detach()
