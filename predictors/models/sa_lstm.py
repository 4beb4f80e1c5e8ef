"""SA-LSTM (paper section III.B): the situation-aware LSTM intent classifier.

Ego features and neighbour features are embedded separately (64 each), the
concatenated embeddings run through an LSTM (hidden 128) over the segment's
history, and a linear layer on its last hidden state gives the logits of
(left, keep, right). With ``use_neighbours=False`` it is the paper's "LSTM
without adjacent feature inputs" baseline.
"""

from __future__ import annotations

import torch
from torch import nn


class SALSTM(nn.Module):
    """x: (batch, history, n_ego + n_neighbour) normalised features, ego columns
    first; returns (batch, 3) logits."""

    def __init__(self, n_ego: int, n_neighbour: int, embedding: int = 64, hidden: int = 128,
                 use_neighbours: bool = True) -> None:
        super().__init__()
        if n_ego < 1:
            raise ValueError(f"SA-LSTM needs at least one ego feature, got {n_ego}")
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
        self.head = nn.Linear(hidden, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = [self.ego_embedding(x[..., : self.n_ego])]
        if self.use_neighbours:
            neighbours = x[..., self.n_ego: self.n_ego + self.n_neighbour]
            parts.append(self.neighbour_embedding(neighbours))
        _, (h, _) = self.lstm(torch.cat(parts, dim=-1))
        return self.head(h[-1])
