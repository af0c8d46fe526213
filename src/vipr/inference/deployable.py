"""The networks of one ViPR frame step as plain modules: what runs eagerly online and what is exported.

Each wraps a trained stage module and applies exactly what that module's own ``forward`` applies
around its network, so that splitting the APR into encoder and heads changes no number:

* :class:`DeployedEncoder`: ``(N, 3, H, W)`` centre-cropped RGB in [0, 1] → ``(N, features)`` encoder
  features, after the APR's normalisation (its training images' ``image_mean``/``image_std``,
  paper §3.1, or per image).
* :class:`DeployedHeads`: the three per-position heads on cached features ``(B, 3, features)`` →
  ``p (B, 3, 3)`` metres (``position_mean + position_scale · p``, as ``APRModule.forward``),
  ``q (B, 3, 4)`` (w, x, y, z), unnormalised; ``at(features, i)``: position i only.
* :class:`DeployedRPR`: zone features ``(B, 3, 2·zones²)`` in pixels → ``Δp (B, 3, 3)`` metres in each
  pair's first camera frame, ``Δq (B, 3, 4)`` (``RPRModule.forward``, its ``input_scale``; §3.2).
* :class:`DeployedPE`: ``PEModule.estimate(p, q, Δp, Δq)`` → ``p_t (B, 3)`` metres, ``q_t (B, 4)`` (§3.3).
* :class:`DeployedFrameHead`, :class:`OnlinePEStep`: for the online PE, the APR head of one frame, and
  one step of the online PE with its state as inputs and outputs (:mod:`vipr.inference.online`).
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.stages.apr import standardise_each


class DeployedEncoder(nn.Module):
    """The APR's normalisation and shared encoder: ``(N, 3, H, W)`` in [0, 1] → ``(N, features)``."""

    def __init__(self, apr: nn.Module):
        super().__init__()
        self.encoder = apr.network.encoder
        self.per_image = apr.hparams.get("normalization", "dataset") == "image"
        self.register_buffer("image_mean", apr.image_mean.detach().clone().view(1, 3, 1, 1))
        self.register_buffer("image_std", apr.image_std.detach().clone().view(1, 3, 1, 1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.per_image:
            return self.encoder(standardise_each(images))
        return self.encoder((images - self.image_mean) / self.image_std)


class DeployedHeads(nn.Module):
    """The APR's regression (temporal LSTM if any, then one head per window position) on cached features."""

    def __init__(self, apr: nn.Module):
        super().__init__()
        # The heads (and the APR+LSTM's temporal LSTM) only, not the encoder: an exported program
        # keeps every parameter of the module it was exported from.
        self.temporal = apr.network.temporal
        self.heads = apr.network.heads
        self.register_buffer("position_mean", apr.position_mean.detach().clone())
        self.register_buffer("position_scale", apr.position_scale.detach().clone())

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # AbsolutePoseNet.regress, step for step.
        if self.temporal is not None:
            features, _ = self.temporal(features)
        poses = [head(features[:, index]) for index, head in enumerate(self.heads)]
        p = torch.stack([p for p, _ in poses], dim=1)
        q = torch.stack([q for _, q in poses], dim=1)
        return self.position_mean + self.position_scale * p, q

    def at(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward(features)`` at window position ``index`` only: ``p (B, 3)``, ``q (B, 4)``.

        Each head reads its own frame's feature (or, with the temporal LSTM, its causal output
        there), so the other heads need not run.
        """
        if self.temporal is not None:
            features, _ = self.temporal(features[:, :index + 1])
        p, q = self.heads[index](features[:, index])
        return self.position_mean + self.position_scale * p, q


    def frame(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Head ``index`` on one frame's features ``(B, F)`` (an APR without a temporal model):
        ``p (B, 3)``, ``q (B, 4)``."""
        if self.temporal is not None:
            raise ValueError("an APR with a temporal LSTM regresses a frame from its window, not on its own")
        p, q = self.heads[index](features)
        return self.position_mean + self.position_scale * p, q


class DeployedRPR(nn.Module):
    """The RPR network with its input scaling: zone features ``(B, 3, 2·zones²)`` → ``Δp``, ``Δq``."""

    def __init__(self, rpr: nn.Module):
        super().__init__()
        self.network = rpr.network
        self.input_scale = float(rpr.hparams.input_scale)

    def forward(self, zones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.network(zones * self.input_scale)


class DeployedPE(nn.Module):
    """The PE stage's ``estimate``: APR poses of t-1, t, t+1 and RPR poses of the three pairs → pose of t."""

    def __init__(self, pe: nn.Module):
        super().__init__()
        self.pe = pe

    def forward(self, p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor,
                dq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.pe.estimate(p, q, dp, dq)


class DeployedFrameHead(nn.Module):
    """The APR's head of window position ``index`` on one frame's features: ``(B, F)`` → ``p (B, 3)`` metres, ``q (B, 4)``."""

    def __init__(self, heads: DeployedHeads, index: int):
        super().__init__()
        if heads.temporal is not None:
            raise ValueError("an APR with a temporal LSTM regresses a frame from its window, not on its own")
        # That head only: an exported program keeps every parameter of the module it was exported from.
        self.head = heads.heads[index]
        self.register_buffer("position_mean", heads.position_mean.detach().clone())
        self.register_buffer("position_scale", heads.position_scale.detach().clone())

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p, q = self.head(features)
        return self.position_mean + self.position_scale * p, q


class OnlinePEStep(nn.Module):
    """One frame of the online PE (``OnlinePEModule.streaming_step``) with the state as tensors.

    Inputs: the state ``p (B, 3), q (B, 4), error (B, 6), covariance (B, 6), memory (B, hidden)``,
    then the APR's pose ``z_p (B, 3)``, ``z_q (B, 4)`` and the RPR's step ``Δp (B, 3)``, ``Δq (B, 4)``.
    Outputs: the new state (five tensors), the output pose ``p (B, 3)``, ``q (B, 4)`` and its
    covariance ``(B, 2, 3, 3)``.
    """

    def __init__(self, pe: nn.Module):
        super().__init__()
        self.pe = pe

    def forward(self, p, q, error, covariance, memory, z_p, z_q, dp, dq):
        state, p_out, q_out, pose_covariance = self.pe.streaming_step((p, q, error, covariance, memory), z_p, z_q, dp, dq)
        return (*state, p_out, q_out, pose_covariance)
