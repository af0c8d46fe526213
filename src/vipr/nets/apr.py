"""The absolute pose regression network (paper §3.1): a time-distributed PoseNet.

An image encoder (the paper's GoogLeNet, or a lighter torchvision network for CPU configs),
shared across time, turns each of the frames t-1, t, t+1 into a feature; one 2048-unit dense head
per frame regresses that frame's pose (p, q). With ``frames=1`` this is PoseNet (Kendall et al.,
the paper's Table 1 baseline); with ``temporal="lstm"`` an LSTM runs over the frames' features
before the heads (the paper's APR+LSTM baseline).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import torch
import torchvision
from torch import nn

from vipr.core.errors import ConfigError
from vipr.core.weights import FROM_CHECKPOINT, fetch_to_hub_cache, load_weights_file

Backbone = Literal["googlenet", "resnet18", "resnet34", "mobilenet_v3_small"]


@dataclass(frozen=True)
class BackboneSpec:
    """A torchvision classification network used up to its global pool."""

    build: Callable[..., nn.Module]
    features: int
    classifier: str  # the attribute replaced by an identity
    unused: tuple[str, ...]  # top-level weights an ImageNet file holds that the encoder drops


BACKBONES: dict[str, BackboneSpec] = {
    "googlenet": BackboneSpec(lambda: torchvision.models.googlenet(weights=None, aux_logits=False, init_weights=True),
                              1024, "fc", ("fc", "aux1", "aux2")),
    "resnet18": BackboneSpec(lambda: torchvision.models.resnet18(weights=None), 512, "fc", ("fc",)),
    "resnet34": BackboneSpec(lambda: torchvision.models.resnet34(weights=None), 512, "fc", ("fc",)),
    "mobilenet_v3_small": BackboneSpec(lambda: torchvision.models.mobilenet_v3_small(weights=None), 576,
                                       "classifier", ("classifier",)),
}
# The paper's encoder's feature width (GoogLeNet).
FEATURE_SIZE = BACKBONES["googlenet"].features
#: ``pretrained`` by name: torchvision's ImageNet weights of the backbone, through its weight enum.
IMAGENET = "imagenet"


def imagenet_weights_file(backbone: str, *, key: str = "model.pretrained_backbone") -> Path:
    """torchvision's ImageNet weights of ``backbone`` (its ``IMAGENET1K_V1`` enum entry), in the
    torch hub cache under ``TORCH_HOME``, downloaded once as torchvision itself does."""
    weights = torchvision.models.get_model_weights(backbone)["IMAGENET1K_V1"]
    return fetch_to_hub_cache(weights.url, key=f"{key} {IMAGENET}",
                              expected=f"torchvision's ImageNet {backbone} weights ({key} /path/to/file.pth)")


class Encoder(nn.Module):
    """A torchvision network up to its global average pool: ``(N, 3, H, W) → (N, features)``.

    Inputs are normalised images (the APR stage does that: the training images' per-channel mean
    subtracted and scaled by their deviation, paper §3 "the mean is subtracted", or per image).
    GoogLeNet with ImageNet weights also applies torchvision's ``transform_input``, which maps
    such inputs to the range those weights were trained on.

    Args:
        backbone: ``googlenet`` (the paper's), ``resnet18``, ``resnet34`` or ``mobilenet_v3_small``.
        pretrained: ``imagenet`` (torchvision's ImageNet weights by name, from the torch hub
            cache, downloaded once), a local file of those weights, or None (random init).
    """

    def __init__(self, backbone: Backbone = "googlenet", pretrained: str | Path | None = None):
        super().__init__()
        if backbone not in BACKBONES:
            raise ConfigError(f"model.backbone {backbone!r}: expected one of {', '.join(BACKBONES)}")
        spec = BACKBONES[backbone]
        network = spec.build()
        if backbone == "googlenet":
            # ImageNet weights expect torchvision's input transform, also once they come from a
            # stage checkpoint of a network that started from them.
            network.transform_input = pretrained is not None
            network.dropout = nn.Identity()
        setattr(network, spec.classifier, nn.Identity())
        if pretrained == IMAGENET:
            pretrained = imagenet_weights_file(backbone)
        if pretrained is not None and pretrained != FROM_CHECKPOINT:
            load_weights_file(network, pretrained, key="model.pretrained_backbone",
                              expected=f"torchvision's ImageNet {backbone} weights", ignore=spec.unused)
        self.backbone = backbone
        self.features = spec.features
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
        backbone: the encoder network (:class:`Encoder`).
        pretrained_backbone: ``imagenet``, a local path of its ImageNet weights, or None for random init.
    """

    def __init__(
        self,
        *,
        frames: int = 3,
        head_width: int = 2048,
        dropout: float = 0.5,
        temporal: Literal["none", "lstm"] = "none",
        lstm_hidden: int = 256,
        backbone: Backbone = "googlenet",
        pretrained_backbone: str | None = None,
    ):
        super().__init__()
        if frames < 1:
            raise ConfigError(f"frames must be >= 1, got {frames}")
        self.frames = frames
        self.encoder = Encoder(backbone, pretrained_backbone)
        self.temporal = (
            nn.LSTM(self.encoder.features, lstm_hidden, batch_first=True) if temporal == "lstm" else None
        )
        head_input = lstm_hidden if self.temporal is not None else self.encoder.features
        # One head per frame: "three separate dense layers (one for each pose)" (§3.1).
        self.heads = nn.ModuleList(PoseHead(head_input, head_width, dropout) for _ in range(frames))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Shared-weight features of every frame: ``(B, T, 3, H, W) → (B, T, 1024)``."""
        if images.dim() != 5 or images.shape[1] != self.frames or images.shape[2] != 3:
            raise ValueError(f"images must have shape (B, {self.frames}, 3, H, W), got {tuple(images.shape)}")
        batch, frames = images.shape[:2]
        return self.encoder(images.flatten(0, 1)).view(batch, frames, self.encoder.features)

    def regress(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses from features ``(B, T, 1024)``: p ``(B, T, 3)``, q ``(B, T, 4)``."""
        if self.temporal is not None:
            features, _ = self.temporal(features)
        poses = [head(features[:, index]) for index, head in enumerate(self.heads)]
        return torch.stack([p for p, _ in poses], dim=1), torch.stack([q for _, q in poses], dim=1)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.regress(self.encode(images))
