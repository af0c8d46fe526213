"""The absolute pose regression network (paper §3.1): a time-distributed PoseNet on GoogLeNet.

A GoogLeNet encoder, shared across time, turns each of the frames t-1, t, t+1 into a 1024-d
feature; one 2048-unit dense head per frame regresses that frame's pose (p, q). With
``frames=1`` this is PoseNet (Kendall et al., the paper's Table 1 baseline); with
``temporal="lstm"`` an LSTM runs over the frames' features before the heads (the paper's
APR+LSTM baseline).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from torch import nn
from torchvision.models import googlenet

from vipr.core.errors import ConfigError
from vipr.core.weights import load_weights_file

FEATURE_SIZE = 1024


def load_googlenet_weights(network: nn.Module, path: str | Path) -> None:
    """Load ImageNet GoogLeNet weights from a local file into ``network``.

    Accepts torchvision's ``googlenet-*.pth`` (a plain state dict) or a dict holding one under
    ``state_dict``. The classifier (``fc``) and auxiliary heads (``aux1``, ``aux2``) are not used
    by the pose regressor; every other key must be present with the right shape.
    """
    load_weights_file(network, path, key="model.pretrained_backbone",
                      expected="torchvision's googlenet-*.pth", ignore=("fc", "aux1", "aux2"))


class GoogLeNetEncoder(nn.Module):
    """GoogLeNet up to its global average pool: ``(N, 3, H, W) → (N, 1024)``.

    Inputs are mean-subtracted images scaled to unit standard deviation per channel (the
    DataModule does that, paper §3 "the mean is subtracted"). With ImageNet weights the network
    also applies torchvision's ``transform_input``, which maps such inputs to the range the
    weights were trained on.
    """

    def __init__(self, pretrained: str | None = None):
        super().__init__()
        network = googlenet(weights=None, aux_logits=False, init_weights=pretrained is None,
                            transform_input=pretrained is not None)
        network.dropout = nn.Identity()
        network.fc = nn.Identity()
        if pretrained is not None:
            load_googlenet_weights(network, pretrained)
        self.network = network

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.network(images)


class PoseHead(nn.Module):
    """Dense head ``(N, F) → p (N, 3), q (N, 4)``; q is unnormalised, as in the paper."""

    def __init__(self, in_features: int, width: int = 2048, dropout: float = 0.5):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(in_features, width), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(width, 7)
        )

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.layers(features)
        return out[..., :3], out[..., 3:]


class AbsolutePoseNet(nn.Module):
    """Time-distributed PoseNet (paper §3.1): ``(B, T, 3, H, W) → p (B, T, 3), q (B, T, 4)``.

    Args:
        frames: T, the frames per sample (3 for the APR: t-1, t, t+1; 1 for PoseNet).
        head_width: units of each frame's dense layer (paper: 2048).
        dropout: dropout before each head's output layer.
        temporal: ``"none"`` (independent frames, the paper's APR) or ``"lstm"`` (an LSTM over
            the T features before the heads, the paper's APR+LSTM baseline).
        lstm_hidden: hidden units of that LSTM.
        pretrained_backbone: local path of ImageNet GoogLeNet weights, or None for random init.
    """

    def __init__(
        self,
        *,
        frames: int = 3,
        head_width: int = 2048,
        dropout: float = 0.5,
        temporal: Literal["none", "lstm"] = "none",
        lstm_hidden: int = 256,
        pretrained_backbone: str | None = None,
    ):
        super().__init__()
        if frames < 1:
            raise ConfigError(f"frames must be >= 1, got {frames}")
        self.frames = frames
        self.encoder = GoogLeNetEncoder(pretrained_backbone)
        self.temporal = (
            nn.LSTM(FEATURE_SIZE, lstm_hidden, batch_first=True) if temporal == "lstm" else None
        )
        head_input = lstm_hidden if self.temporal is not None else FEATURE_SIZE
        # One head per frame: "three separate dense layers (one for each pose)" (§3.1).
        self.heads = nn.ModuleList(PoseHead(head_input, head_width, dropout) for _ in range(frames))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Shared-weight features of every frame: ``(B, T, 3, H, W) → (B, T, 1024)``."""
        if images.dim() != 5 or images.shape[1] != self.frames or images.shape[2] != 3:
            raise ValueError(f"images must have shape (B, {self.frames}, 3, H, W), got {tuple(images.shape)}")
        batch, frames = images.shape[:2]
        return self.encoder(images.flatten(0, 1)).view(batch, frames, FEATURE_SIZE)

    def regress(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses from features ``(B, T, 1024)``: p ``(B, T, 3)``, q ``(B, T, 4)``."""
        if self.temporal is not None:
            features, _ = self.temporal(features)
        poses = [head(features[:, index]) for index, head in enumerate(self.heads)]
        return torch.stack([p for p, _ in poses], dim=1), torch.stack([q for _, q in poses], dim=1)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.regress(self.encode(images))
