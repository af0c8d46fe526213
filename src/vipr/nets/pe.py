"""The 6DoF pose estimation network (paper §3.3): stacked LSTMs fusing absolute and relative poses.

Input per window: for the frames t-1, t, t+1 the APR's absolute pose ``[p, q]`` and the RPR's
relative pose to the next frame ``[Δp, Δq]`` with Δp rotated back into the world frame with the
APR orientation (paper eq. 3), i.e. ``(B, 3, 14)``. Two stacked LSTMs and two dense layers
regress the pose of frame t.
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.core.geometry import quaternion_normalize, quaternion_rotate

INPUT_SIZE = 14


def pose_estimation_inputs(p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
    """The PE input ``(B, 3, 14)`` from APR and RPR outputs (paper §3.3, Fig. 4).

    Args:
        p, q: the APR's absolute poses of frames t-1, t, t+1: ``(B, 3, 3)`` and ``(B, 3, 4)``.
        dp, dq: the RPR's relative poses of the pairs (t-1,t), (t,t+1), (t+1,t+2):
            ``(B, 3, 3)`` in each pair's first camera frame and ``(B, 3, 4)``.

    Returns:
        ``[p, q, Δp_world, Δq]`` per frame, where ``Δp_world = R(q) Δp`` is the displacement
        rotated back into the world frame with the APR's orientation (paper eq. 3), so that
        ``p_n + Δp_world,n`` estimates ``p_{n+1}``.
    """
    for name, tensor, size in (("p", p, 3), ("q", q, 4), ("dp", dp, 3), ("dq", dq, 4)):
        if tensor.dim() != 3 or tensor.shape[1:] != (3, size):
            raise ValueError(f"{name} must have shape (B, 3, {size}), got {tuple(tensor.shape)}")
    q_unit = quaternion_normalize(q)
    return torch.cat([p, q_unit, quaternion_rotate(q_unit, dp), quaternion_normalize(dq)], dim=-1)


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
