"""The end-to-end ViPR variant (paper §6, "Influence of RPR"): APR encoder ⊕ RPR LSTM → pose heads.

The CNN-encoder output of the APR (1024 per frame for GoogLeNet) is concatenated with the RPR's LSTM output
for the pair that starts at that frame (``hidden`` per pair), and one dense head per frame
regresses the absolute pose. Frames t-1, t, t+1 pair with (t-1,t), (t,t+1), (t+1,t+2).
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.nets.apr import Backbone, Encoder, PoseHead


class EndToEndPoseNet(nn.Module):
    """``images (B, 3, 3, H, W)``, ``zones (B, 3, F)`` (F = 2·zones², 512 for 16 × 16) → p ``(B, 3, 3)``, q ``(B, 3, 4)`` (unnormalised).

    Args:
        head_width, dropout: the per-frame heads (as the APR's).
        rpr_hidden, rpr_layers: the RPR LSTM's widths (as :class:`~vipr.nets.rpr.RelativePoseNet`).
        backbone: the APR's encoder network.
    """

    def __init__(self, *, head_width: int = 2048, dropout: float = 0.5, rpr_hidden: int = 64, rpr_layers: int = 3,
                 zone_features: int = 512, backbone: Backbone = "googlenet"):
        super().__init__()
        self.encoder = Encoder(backbone)
        self.lstm = nn.LSTM(zone_features, rpr_hidden, num_layers=rpr_layers, batch_first=True)
        self.heads = nn.ModuleList(PoseHead(self.encoder.features + rpr_hidden, head_width, dropout) for _ in range(3))

    def forward(self, images: torch.Tensor, zones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if images.dim() != 5 or images.shape[1] != 3 or zones.shape[:2] != (images.shape[0], 3):
            raise ValueError(f"expected images (B, 3, 3, H, W) and zones (B, 3, F), got {tuple(images.shape)} "
                             f"and {tuple(zones.shape)}")
        batch = images.shape[0]
        features = self.encoder(images.flatten(0, 1)).view(batch, 3, self.encoder.features)
        motion, _ = self.lstm(zones)
        joint = torch.cat([features, motion], dim=-1)
        poses = [head(joint[:, index]) for index, head in enumerate(self.heads)]
        return torch.stack([p for p, _ in poses], dim=1), torch.stack([q for _, q in poses], dim=1)

    @torch.no_grad()
    def initialise_from(self, apr_network: nn.Module, rpr_network: nn.Module) -> None:
        """Copy the APR's encoder and heads and the RPR's LSTM; the heads' new RPR inputs start at
        zero weight, so the initialised network predicts exactly what the APR predicts."""
        self.encoder.load_state_dict(apr_network.encoder.state_dict())
        self.lstm.load_state_dict(rpr_network.lstm.state_dict())
        for head, apr_head in zip(self.heads, apr_network.heads):
            first, apr_first = head.layers[0], apr_head.layers[0]
            first.weight.zero_()
            first.weight[:, :self.encoder.features].copy_(apr_first.weight)
            first.bias.copy_(apr_first.bias)
            head.layers[-1].load_state_dict(apr_head.layers[-1].state_dict())
