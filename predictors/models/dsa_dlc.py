"""DSA-DLC (paper section II.C): the driving-style-aware lane-change decision model.

Inputs, all from one segment of ``history`` frames in the ``dsa_dlc`` layout:
the ten traffic factors of eq. 6 at the last frame, the vehicle's own driving
operation picture (DOP: its operations over the window as a channels x time
array) and its neighbours' DOP. One CNN reads the own DOP, another the
neighbours'; the own-DOP code also feeds a driving-style head F_DS(D)
(sigmoid: 0 defensive .. 1 aggressive); a fully connected head f_theta takes
the factors, both CNN codes and the style and gives the logits of
(left, keep, right). Training minimises eq. 7 (cross-entropy on the
decision) plus an auxiliary style loss where the style is known.
"""

from __future__ import annotations

import torch
from torch import nn


def _dop_cnn(channels: int, width: int, code: int) -> nn.Sequential:
    # 1-D convolutions over the time axis of the (channels x time) DOP.
    return nn.Sequential(
        nn.Conv1d(channels, width, kernel_size=3, padding=1), nn.ReLU(),
        nn.Conv1d(width, width, kernel_size=3, padding=1), nn.ReLU(),
        nn.AdaptiveMaxPool1d(1), nn.Flatten(), nn.Linear(width, code), nn.ReLU(),
    )


class DSADLC(nn.Module):
    """x: (batch, history, n_factors + n_own + n_neighbour) normalised features in
    that group order; forward returns (logits (batch, 3), style (batch,) in [0, 1])."""

    def __init__(self, n_factors: int, n_own: int, n_neighbour: int, cnn_width: int = 32,
                 code: int = 32, hidden: int = 64) -> None:
        super().__init__()
        self.sizes = (n_factors, n_own, n_neighbour)
        self.factor_net = nn.Sequential(nn.Linear(n_factors, code), nn.ReLU())
        self.own_cnn = _dop_cnn(n_own, cnn_width, code)
        self.neighbour_cnn = _dop_cnn(n_neighbour, cnn_width, code)
        self.style_head = nn.Linear(code, 1)
        self.decision = nn.Sequential(
            nn.Linear(3 * code + 1, hidden), nn.ReLU(), nn.Linear(hidden, 3))

    def style(self, x: torch.Tensor) -> torch.Tensor:
        """(batch,) driving-style estimate alone: the own-DOP CNN and F_DS only."""
        n_f, n_o, _ = self.sizes
        return self.style_of_own_dop(x[:, :, n_f: n_f + n_o])

    def style_of_own_dop(self, own: torch.Tensor) -> torch.Tensor:
        """:meth:`style` from the own-DOP columns alone: own (batch, history, n_own),
        normalised."""
        return torch.sigmoid(self.style_head(self.own_cnn(own.transpose(1, 2)))).squeeze(-1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n_f, n_o, n_n = self.sizes
        factors = x[:, -1, :n_f]
        own = x[:, :, n_f: n_f + n_o].transpose(1, 2)
        neighbour = x[:, :, n_f + n_o: n_f + n_o + n_n].transpose(1, 2)
        own_code = self.own_cnn(own)
        style = torch.sigmoid(self.style_head(own_code)).squeeze(-1)
        joint = torch.cat([self.factor_net(factors), own_code, self.neighbour_cnn(neighbour),
                           style.unsqueeze(-1)], dim=-1)
        return self.decision(joint), style
