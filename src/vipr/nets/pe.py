"""The 6DoF pose estimation network (paper §3.3): stacked LSTMs fusing absolute and relative poses.

Input per window: for the frames t-1, t, t+1 the APR's absolute pose ``[p, q]`` and the RPR's
relative pose to the next frame ``[Δp, Δq]`` with Δp rotated back into the world frame with the
APR orientation (paper eq. 3), i.e. ``(B, 3, 14)``. Two stacked LSTMs and two dense layers
regress the pose of frame t.
"""

from __future__ import annotations

import torch
from torch import nn

INPUT_SIZE = 14


class PoseEstimationNet(nn.Module):
    """``(B, 3, 14)`` → ``p (B, 3)``, ``q (B, 4)`` (unnormalised) for frame t.

    Args:
        hidden: units of each LSTM. With the defaults (64, and ``fc_hidden`` 20) the network
            has 55,207 trainable parameters, against the paper's 55,239.
        layers: stacked LSTMs (paper: 2).
        fc_hidden: units of the first dense layer.
    """

    def __init__(self, *, hidden: int = 64, layers: int = 2, fc_hidden: int = 20):
        super().__init__()
        self.lstm = nn.LSTM(INPUT_SIZE, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, fc_hidden), nn.ReLU(inplace=True), nn.Linear(fc_hidden, 7))

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if inputs.dim() != 3 or inputs.shape[-1] != INPUT_SIZE:
            raise ValueError(f"PE inputs must have shape (B, 3, {INPUT_SIZE}), got {tuple(inputs.shape)}")
        out, _ = self.lstm(inputs)
        pose = self.head(out[:, -1])
        return pose[..., :3], pose[..., 3:]
