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

import numpy as np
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


class FrozenSALSTM:
    """Inference-only copy of a trained :class:`SALSTM` that takes the raw
    (unnormalised) features: the same logits to float32 round-off (within 1e-5),
    0.1-0.15 ms faster than ``nn.LSTM`` for a scene's batch (50 x 6 steps) on one
    core. (The planner's decisions do not move with that round-off now that its QP
    solves converge; while they ran to the iteration cap, 21 of 1028 did.)

    At construction the input normalisation x -> (x - mean) / std is folded into
    the embedding weights (in float64), the two embeddings become one
    block-diagonal product, the LSTM's two biases one, and its gates are reordered
    to (i, f, o, g) so one sigmoid covers three of them. Each call then does the
    input projection of every step in one matrix product, skips the recurrent
    product of the first step (h0 = 0) and updates the gate buffer in place.
    The weights are copied: later changes to ``model`` are not seen.

    mean, std: (n_ego + n_neighbour,) the checkpoint's normalisation.
    """

    def __init__(self, model: SALSTM, mean: np.ndarray, std: np.ndarray) -> None:
        n_in = model.n_ego + (model.n_neighbour if model.use_neighbours else 0)
        if model.lstm.num_layers != 1 or model.lstm.bidirectional:
            raise ValueError("FrozenSALSTM needs a one-layer, one-direction LSTM")
        mean64 = np.asarray(mean, dtype=np.float64)
        std64 = np.asarray(std, dtype=np.float64)
        if mean64.shape[0] < n_in or std64.shape != mean64.shape:
            raise ValueError(f"FrozenSALSTM: normalisation of {mean64.shape[0]} features, the "
                             f"model reads {n_in}")
        blocks = [(model.ego_embedding[0], slice(0, model.n_ego))]
        if model.use_neighbours:
            blocks.append((model.neighbour_embedding[0],
                           slice(model.n_ego, model.n_ego + model.n_neighbour)))
        layers = [(_param(layer, "weight").double().numpy(),  # (out, in)
                   _param(layer, "bias").double().numpy(), columns) for layer, columns in blocks]
        width = sum(w.shape[0] for w, _, _ in layers)
        weight = np.zeros((n_in, width))  # x @ weight: (n_in, width)
        bias = np.zeros(width)
        start = 0
        for w, b, columns in layers:
            scaled = w / std64[columns]
            weight[columns, start: start + w.shape[0]] = scaled.T
            bias[start: start + w.shape[0]] = b - scaled @ mean64[columns]
            start += w.shape[0]
        lstm = model.lstm
        hidden = lstm.hidden_size
        order = np.r_[0: 2 * hidden, 3 * hidden: 4 * hidden, 2 * hidden: 3 * hidden]  # i f o g
        self.n_features = n_in
        self.hidden = hidden
        self._embedding_weight = torch.from_numpy(weight.astype(np.float32))
        self._embedding_bias = torch.from_numpy(bias.astype(np.float32))
        self._ih = _param(lstm, "weight_ih_l0")[order].T.contiguous()  # (width, 4 hidden)
        self._hh = _param(lstm, "weight_hh_l0")[order].T.contiguous()  # (hidden, 4 hidden)
        self._gate_bias = (_param(lstm, "bias_ih_l0").double()
                           + _param(lstm, "bias_hh_l0").double())[order].float()
        self._head_weight = _param(model.head, "weight").T.contiguous()  # (hidden, 3)
        self._head_bias = _param(model.head, "bias").clone()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """x: (batch, history, n_features) raw float32 features -> (batch, 3) logits."""
        batch, steps, _ = x.shape
        h3, h4 = 3 * self.hidden, 4 * self.hidden
        with torch.inference_mode():
            time_major = x[..., : self.n_features].transpose(0, 1).reshape(steps * batch, -1)
            embedded = torch.addmm(self._embedding_bias, time_major,
                                   self._embedding_weight).relu_()
            gates = torch.addmm(self._gate_bias, embedded, self._ih).view(steps, batch, h4)
            c: torch.Tensor | None = None
            h = torch.empty(0)
            for t in range(steps):
                g = gates[t] if c is None else gates[t].addmm_(h, self._hh)
                sig = g[:, :h3].sigmoid_()
                candidate = g[:, h3:].tanh_()
                if c is None:  # c0 = 0: no forget term
                    c = sig[:, : self.hidden] * candidate
                else:
                    c.mul_(sig[:, self.hidden: 2 * self.hidden]).addcmul_(
                        sig[:, : self.hidden], candidate)
                h = torch.tanh(c).mul_(sig[:, 2 * self.hidden: h3])
            return torch.addmm(self._head_bias, h, self._head_weight)


def _param(module: nn.Module, name: str) -> torch.Tensor:
    return module.get_parameter(name).detach()

