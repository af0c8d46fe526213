"""The networks of one ViPR frame step as plain modules: what runs eagerly online and what is exported.

Each wraps a trained stage module and applies exactly what that module's own ``forward`` applies
around its network, so that splitting the APR into encoder and heads changes no number:

* :class:`DeployedEncoder`: ``(N, 3, H, W)`` centre-cropped RGB in [0, 1] → ``(N, features)`` encoder
  features, after the APR network's own normalisation (:class:`~vipr.nets.apr.ImageNormalisation`).
* :class:`DeployedHeads`: the APR network's :class:`~vipr.nets.apr.PoseRegressor` on cached features
  ``(B, 3, features)`` → ``p (B, 3, 3)`` metres, ``q (B, 3, 4)`` (w, x, y, z), unnormalised;
  ``at(features, i)``: position i only.
* :class:`DeployedRPR`: zone features ``(B, 3, 2·zones²)`` in pixels → ``Δp (B, 3, 3)`` metres in each
  pair's first camera frame, ``Δq (B, 3, 4)`` (``RPRModule.forward``, its ``input_scale``; §3.2).
* :class:`DeployedPE`: ``PEModule.estimate(p, q, Δp, Δq)`` → ``p_t (B, 3)`` metres, ``q_t (B, 4)`` (§3.3).
* :class:`DeployedFrameHead`, :class:`OnlinePEStep`: for the online PE, the APR head of one frame, and
  one step of the online PE with its state as inputs and outputs (:mod:`vipr.inference.online`).
"""

from __future__ import annotations

import torch
from torch import nn



class DeployedEncoder(nn.Module):
    """The APR's normalisation and shared encoder: ``(N, 3, H, W)`` in [0, 1] → ``(N, features)``."""

    def __init__(self, apr: nn.Module):
        super().__init__()
        self.normalise = apr.network.normalise
        self.encoder = apr.network.encoder

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(self.normalise(images))


class DeployedHeads(nn.Module):
    """The APR's regression (temporal LSTM if any, then one head per window position) on cached features."""

    def __init__(self, apr: nn.Module):
        super().__init__()
        # The regressor only, not the encoder: an exported program keeps every parameter of the
        # module it was exported from.
        self.regressor = apr.network.regressor

    @property
    def temporal(self) -> nn.Module | None:
        return self.regressor.temporal

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.regressor(features)

    def at(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward(features)`` at window position ``index`` only: ``p (B, 3)``, ``q (B, 4)``."""
        return self.regressor.at(features, index)

    def frame(self, features: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Head ``index`` on one frame's features ``(B, F)`` (an APR without a temporal model):
        ``p (B, 3)``, ``q (B, 4)``."""
        return self.regressor.frame(features, index)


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
        # That head only: an exported program keeps every parameter of the module it was exported from.
        self.regressor = heads.regressor.only(index)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.regressor.frame(features, 0)


class OnlinePEStep(nn.Module):
    """One frame of the online PE (``OnlinePEModule.streaming_step``) with the state as tensors.

    Inputs: the state ``p (B, 3), q (B, 4), error (B, 6), covariance (B, 12, 12), memory (B, hidden)``,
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
