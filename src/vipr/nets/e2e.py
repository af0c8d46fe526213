"""The end-to-end ViPR variant (paper §6, "Influence of RPR"): APR encoder ⊕ RPR LSTM → pose heads.

The CNN-encoder output of the APR (1024 per frame for GoogLeNet) is concatenated with the RPR's LSTM output
for the pair that starts at that frame (``hidden`` per pair), and one dense head per frame
regresses the absolute pose. Frames t-1, t, t+1 pair with (t-1,t), (t,t+1), (t+1,t+2).
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.nets.apr import Backbone, Encoder, ImageNormalisation, PoseHead, PoseRegressor


class EndToEndPoseNet(nn.Module):
    """``images (B, 3, 3, H, W)`` in [0, 1], ``zones (B, 3, F)`` (F = 2·zones², 512 for 16 × 16, scaled
    as the RPR takes them) → p ``(B, 3, 3)`` metres, q ``(B, 3, 4)`` (unnormalised).

    As the APR's network, it holds its normalisation of images and positions (``normalise``,
    ``regressor``; :mod:`vipr.nets.apr`), taken from the APR by :meth:`initialise_from`.

    Args:
        head_width, dropout: the per-frame heads (as the APR's).
        rpr_hidden, rpr_layers: the RPR LSTM's widths (as :class:`~vipr.nets.rpr.RelativePoseNet`).
        backbone: the APR's encoder network.
        normalization: the APR's image normalisation (:class:`~vipr.nets.apr.ImageNormalisation`).
    """

    def __init__(self, *, head_width: int = 2048, dropout: float = 0.5, rpr_hidden: int = 64, rpr_layers: int = 3,
                 zone_features: int = 512, backbone: Backbone = "googlenet", normalization: str = "dataset"):
        super().__init__()
        self.normalise = ImageNormalisation(normalization)
        self.encoder = Encoder(backbone)
        self.lstm = nn.LSTM(zone_features, rpr_hidden, num_layers=rpr_layers, batch_first=True)
        self.regressor = PoseRegressor(nn.ModuleList(PoseHead(self.encoder.features + rpr_hidden, head_width, dropout)
                                                     for _ in range(3)))

    def forward(self, images: torch.Tensor, zones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if images.dim() != 5 or images.shape[1] != 3 or zones.shape[:2] != (images.shape[0], 3):
            raise ValueError(f"expected images (B, 3, 3, H, W) and zones (B, 3, F), got {tuple(images.shape)} "
                             f"and {tuple(zones.shape)}")
        batch = images.shape[0]
        features = self.encoder(self.normalise(images.flatten(0, 1))).view(batch, 3, self.encoder.features)
        motion, _ = self.lstm(zones)
        return self.regressor(torch.cat([features, motion], dim=-1))

    @torch.no_grad()
    def initialise_from(self, apr_network: nn.Module, rpr_network: nn.Module) -> None:
        """Copy the APR's normalisation, encoder and heads and the RPR's LSTM; the heads' new RPR
        inputs start at zero weight, so the initialised network predicts exactly what the APR predicts."""
        self.normalise.mode = apr_network.normalise.mode
        self.normalise.load_state_dict(apr_network.normalise.state_dict())
        self.encoder.load_state_dict(apr_network.encoder.state_dict())
        self.lstm.load_state_dict(rpr_network.lstm.state_dict())
        self.regressor.position_mean.copy_(apr_network.regressor.position_mean)
        self.regressor.position_scale.copy_(apr_network.regressor.position_scale)
        for head, apr_head in zip(self.regressor.heads, apr_network.regressor.heads):
            first, apr_first = head.layers[0], apr_head.layers[0]
            first.weight.zero_()
            first.weight[:, :self.encoder.features].copy_(apr_first.weight)
            first.bias.copy_(apr_first.bias)
            head.layers[-1].load_state_dict(apr_head.layers[-1].state_dict())
