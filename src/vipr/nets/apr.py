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


class ImageNormalisation(nn.Module):
    """Images ``(..., 3, H, W)`` in [0, 1] as the encoder takes them.

    ``dataset``: less the training images' per-channel mean, over their deviation (paper §3, "the
    mean is subtracted"; buffers set from the training statistics, so they travel in the
    checkpoint); ``image``: each image less its own per-channel mean, over its own deviation,
    which cancels a global change of gain or colour temperature between recordings.
    """

    def __init__(self, mode: Literal["dataset", "image"] = "dataset"):
        super().__init__()
        if mode not in ("dataset", "image"):
            raise ConfigError(f"model.normalization {mode!r}: expected dataset or image")
        self.mode = mode
        self.register_buffer("image_mean", torch.full((3,), 0.5))
        self.register_buffer("image_std", torch.full((3,), 0.25))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.mode == "image":
            return standardise_each(images)
        return (images - self.image_mean.view(3, 1, 1)) / self.image_std.view(3, 1, 1)


def standardise_each(images: torch.Tensor) -> torch.Tensor:
    """Each image ``(..., 3, H, W)`` less its own per-channel mean, over its own per-channel deviation."""
    mean = images.mean(dim=(-2, -1), keepdim=True)
    return (images - mean) / images.std(dim=(-2, -1), keepdim=True).clamp_min(1e-3)


class PoseRegressor(nn.Module):
    """Features to poses: ``(B, T, F)`` → ``p (B, T, 3)`` metres (world), ``q (B, T, 4)`` (w, x, y, z,
    unnormalised, as in the paper).

    The temporal LSTM if any (the APR+LSTM baseline), then one head per window position (§3.1:
    "three separate dense layers (one for each pose)"); the heads regress positions relative to
    the training trajectory, ``position_mean + position_scale · p`` is metres (buffers set from
    the training statistics).
    """

    def __init__(self, heads: nn.ModuleList, temporal: nn.LSTM | None = None):
        super().__init__()
        self.temporal = temporal
        self.heads = heads
        self.register_buffer("position_mean", torch.zeros(3))
        self.register_buffer("position_scale", torch.ones(()))

    @classmethod
    def build(cls, features: int, *, frames: int, head_width: int, dropout: float,
              temporal: Literal["none", "lstm"], lstm_hidden: int) -> PoseRegressor:
        lstm = nn.LSTM(features, lstm_hidden, batch_first=True) if temporal == "lstm" else None
        head_input = lstm_hidden if lstm is not None else features
        return cls(nn.ModuleList(PoseHead(head_input, head_width, dropout) for _ in range(frames)), lstm)

    def metres(self, p: torch.Tensor) -> torch.Tensor:
        return self.position_mean + self.position_scale * p

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.temporal is not None:
            features, _ = self.temporal(features)
        poses = [head(features[:, index]) for index, head in enumerate(self.heads)]
        return self.metres(torch.stack([p for p, _ in poses], dim=1)), torch.stack([q for _, q in poses], dim=1)

    def at(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward(features)`` at window position ``index`` only: ``p (B, 3)``, ``q (B, 4)``.

        Each head reads its own frame's feature (or, with the temporal LSTM, its causal output
        there), so the other heads need not run.
        """
        if self.temporal is not None:
            features, _ = self.temporal(features[:, :index + 1])
        p, q = self.heads[index](features[:, index])
        return self.metres(p), q

    def frame(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Head ``index`` on one frame's features ``(B, F)`` (an APR without a temporal model):
        ``p (B, 3)`` metres, ``q (B, 4)``."""
        if self.temporal is not None:
            raise ValueError("an APR with a temporal LSTM regresses a frame from its window, not on its own")
        p, q = self.heads[index](features)
        return self.metres(p), q

    def each_head(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every head on the same frame's features ``(B, F)``: ``p (B, heads, 3)`` metres, ``q (B, heads, 4)``."""
        poses = [self.frame(features, index) for index in range(len(self.heads))]
        return torch.stack([p for p, _ in poses], dim=1), torch.stack([q for _, q in poses], dim=1)

    def only(self, index: int) -> PoseRegressor:
        """A regressor of head ``index`` alone, sharing its weights (an exported program keeps
        every parameter of the module it was exported from)."""
        if self.temporal is not None:
            raise ValueError("an APR with a temporal LSTM regresses a frame from its window, not on its own")
        single = PoseRegressor(nn.ModuleList([self.heads[index]]))
        single.position_mean.copy_(self.position_mean)
        single.position_scale.copy_(self.position_scale)
        return single


class AbsolutePoseNet(nn.Module):
    """Time-distributed PoseNet (paper §3.1): ``(B, T, 3, H, W)`` images in [0, 1] → ``p (B, T, 3)``
    metres (world), ``q (B, T, 4)``.

    ``normalise`` (:class:`ImageNormalisation`), the shared ``encoder`` (:class:`Encoder`) and the
    ``regressor`` (:class:`PoseRegressor`): the network holds its normalisation of images and of
    positions, so that everything that runs it (the stage, the deployable heads) runs the same
    thing.

    Args:
        frames: T, the frames per sample, centred on t: 3 for the APR (t-1, t, t+1), 1 for
            PoseNet (t).
        head_width: units of each frame's dense layer (paper: 2048).
        dropout: dropout before each head's output layer.
        temporal: ``none`` (independent frames, the paper's APR) or ``lstm`` (an LSTM over the T
            features before the heads, the paper's APR+LSTM baseline).
        lstm_hidden: hidden units of that LSTM.
        backbone: the image encoder (:class:`Encoder`), ``googlenet`` (the paper's) or a lighter
            torchvision network for a CPU (``resnet18``, ``resnet34``, ``mobilenet_v3_small``).
        pretrained_backbone: ``imagenet`` (torchvision's ImageNet weights of the backbone by
            name, from the torch hub cache under ``TORCH_HOME``, downloaded once), a local path to
            such a file (``googlenet-*.pth``), or None to train from scratch.
        normalization: ``dataset`` subtracts the training images' per-channel mean and divides by
            their deviation (paper §3); ``image`` standardises each image by its own, which
            cancels a global change of gain or colour temperature between recordings
            (:class:`ImageNormalisation`).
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
        normalization: Literal["dataset", "image"] = "dataset",
    ):
        super().__init__()
        if frames < 1:
            raise ConfigError(f"frames must be >= 1, got {frames}")
        self.frames = frames
        self.normalise = ImageNormalisation(normalization)
        self.encoder = Encoder(backbone, pretrained_backbone)
        self.regressor = PoseRegressor.build(self.encoder.features, frames=frames, head_width=head_width,
                                             dropout=dropout, temporal=temporal, lstm_hidden=lstm_hidden)

    @torch.no_grad()
    def set_statistics(self, statistics) -> None:
        """The training images' per-channel mean and deviation and the trajectory's centre and
        scale (:class:`~vipr.data.statistics.TrainingStatistics`)."""
        self.normalise.image_mean.copy_(torch.tensor(statistics.image_mean))
        self.normalise.image_std.copy_(torch.tensor(statistics.image_std))
        self.regressor.position_mean.copy_(torch.tensor(statistics.position_mean))
        self.regressor.position_scale.fill_(statistics.position_scale)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Shared-weight features of every frame: ``(B, T, 3, H, W)`` in [0, 1] → ``(B, T, features)``."""
        if images.dim() != 5 or images.shape[1] != self.frames or images.shape[2] != 3:
            raise ValueError(f"images must have shape (B, {self.frames}, 3, H, W), got {tuple(images.shape)}")
        batch, frames = images.shape[:2]
        return self.encoder(self.normalise(images.flatten(0, 1))).view(batch, frames, self.encoder.features)

    def regress(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses from features ``(B, T, features)``: p ``(B, T, 3)`` metres, q ``(B, T, 4)``."""
        return self.regressor(features)

    def head_poses(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each head's pose of each single frame ``(B, 3, H, W)``: p ``(B, heads, 3)`` metres, q ``(B, heads, 4)``."""
        return self.regressor.each_head(self.encoder(self.normalise(images)))

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.regress(self.encode(images))
