"""The relative pose regression network (paper §3.2): stacked LSTMs over optical-flow zone features.

Input: the zone features of the three frame pairs (t-1,t), (t,t+1), (t+1,t+2) of a window,
``(B, 3, 2·Z²)``: the mean u and v in each of Z × Z zones (:mod:`vipr.flow.zones`; Z is
``dataset.flow.zones``, the paper's 16 gives 512). Three stacked LSTMs run over the three pairs;
two dense layers regress each pair's relative pose: the displacement
``Δp`` in the first camera's frame (3) and the rotation ``Δq`` (4), docs/design.md §2.
"""

from __future__ import annotations

import torch
from torch import nn


class RelativePoseNet(nn.Module):
    """``(B, P, F)`` zone features of P pairs → ``Δp (B, P, 3)``, ``Δq (B, P, 4)`` (unnormalised).

    Args:
        input_size: F, features per pair (paper: 2 × 256 = 512).
        hidden: units of each LSTM. The paper does not give its widths; with the default 64
            (and ``fc_hidden`` 16) the network has 215,687 trainable parameters, against the
            paper's 214,605.
        layers: stacked LSTMs (paper: 3).
        fc_hidden: units of the first dense layer.
        dropout: between the LSTM layers.
    """

    def __init__(self, *, input_size: int = 512, hidden: int = 64, layers: int = 3, fc_hidden: int = 16,
                 dropout: float = 0.0):
        super().__init__()
        self.lstm = nn.LSTM(input_size, hidden, num_layers=layers, batch_first=True,
                            dropout=dropout if layers > 1 else 0.0)
        self.head = nn.Sequential(nn.Linear(hidden, fc_hidden), nn.ReLU(inplace=True), nn.Linear(fc_hidden, 7))

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if features.dim() != 3:
            raise ValueError(f"zone features must have shape (B, pairs, features), got {tuple(features.shape)}")
        out, _ = self.lstm(features)
        pose = self.head(out)
        return pose[..., :3], pose[..., 3:]
