"""On-device augmentation and crops of APR input windows (kornia), one code path for CPU and GPU.

Training: the evaluation's centre crop (or the whole frame), jittered by a small random shift and
zoom (PoseNet's random crops), colour jitter and, with ``lighting``, what a recording under other
light looks like: another colour temperature (kornia's Planckian jitter), a lighting gradient
across the image and more sensor noise. The hue shift is a rotation of each pixel's colour about
the grey axis of RGB space (:class:`RandomHueRotation`), one 3×3 matrix per sample. The random
parameters are the same for all frames of one sample (so the frames of a window stay
consistent, as camera images of one moment would) and differ across samples. Evaluation: the
centre crop.

Why not a random *resized* crop over most of the image: a pose regressor learns what a view
at a pose looks like. Training on crops that cover 60–100 % of the image, squeezed to a square,
while evaluating on the 59 % centre square of a 4:3 frame shows the network wider and distorted
views in training than in testing, and large zooms look like forward motion (label noise on
the position). On the quickstart data that left the APR near the mean position (docs/training.md, "APR").
"""

from __future__ import annotations

import math

import kornia.augmentation as K
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch import nn


class RandomHueRotation(K.RandomHue):
    """Shift the hue of ``(B, 3, H, W)`` RGB in [0, 1] by a random angle: kornia's RandomHue
    (its range in turns of the hue circle, its sampling and ``p``), applied as a rotation about
    the grey axis (1, 1, 1)/√3 instead of through HSV.

    HSV's hue is the angle of a colour around that axis, so a rotation by θ shifts it by about θ
    (exactly for θ = ±120°), keeps greys grey and keeps the mean of R, G and B; saturated colours
    rotated out of the RGB cube are clipped, where HSV keeps their largest and smallest channel.
    Why not HSV: its conversions are tens of elementwise passes over the image, the costliest
    step of the training augmentation on a CPU (benchmarks/README.md, "throughput.py", with the
    seed comparison that made it the default); this is one 3×3 matrix per image. The sign
    follows HSV: a positive shift turns red towards green.
    """

    def apply_transform(self, input: torch.Tensor, params: dict, flags: dict,
                        transform: torch.Tensor | None = None) -> torch.Tensor:
        angle = params["hue_factor"].to(input.device, input.dtype) * (2.0 * math.pi)
        axis = torch.full((3,), 1.0 / math.sqrt(3.0), device=input.device, dtype=input.dtype)
        rotation = axis_angle_to_rotation_matrix(angle[:, None] * axis)  # (B, 3, 3)
        rotated = torch.einsum("bij,bjhw->bihw", rotation, input.clamp(0.0, 1.0))
        return rotated.clamp_(0.0, 1.0)


class WindowAugmentation(nn.Module):
    """``(B, T, 3, H, W)`` uint8 or float in [0, 1] → ``(B, T, 3, crop, crop)`` float in [0, 1].

    Args:
        crop: side of the square centre crop (paper: 224); None keeps the whole frame.
        scale: range of the random zoom applied before the centre crop (training); 1 keeps the
            evaluation crop's field of view, 1.1 narrows it by 10 %.
        shift: largest random shift of the crop, as a fraction of the image size (training).
        brightness, contrast, saturation: colour jitter strengths (training, kornia's
            ColorJitter); 0 disables.
        hue: largest hue shift in turns of the hue circle (training, :class:`RandomHueRotation`,
            after the colour jitter); 0 disables.
        lighting: also jitter colour temperature (Planckian, p 0.7), add a linear lighting
            gradient (gain up to 0.3, p 0.5) and Gaussian noise (σ 0.02, p 0.5) in training.
    """

    def __init__(
        self,
        crop: int | None = 224,
        scale: tuple[float, float] = (1.0, 1.1),
        shift: float = 0.03,
        brightness: float = 0.3,
        contrast: float = 0.3,
        saturation: float = 0.3,
        hue: float = 0.02,
        lighting: bool = False,
    ):
        super().__init__()
        if not 0 < scale[0] <= scale[1]:
            raise ValueError(f"scale must be an increasing range of positive zooms, got {scale}")
        self.crop = crop
        steps = []
        if scale != (1.0, 1.0) or shift > 0:
            steps.append(K.RandomAffine(degrees=0.0, translate=(shift, shift), scale=tuple(scale), p=1.0,
                                        padding_mode="border"))
        if crop is not None:
            steps.append(K.CenterCrop((crop, crop)))
        if max(brightness, contrast, saturation) > 0:
            steps.append(K.ColorJitter(brightness, contrast, saturation, 0.0, p=1.0))
        if hue > 0:
            steps.append(RandomHueRotation((-hue, hue), p=1.0))
        if lighting:
            steps += [K.RandomPlanckianJitter(mode="blackbody", p=0.7), K.RandomLinearIllumination(gain=(0.01, 0.3), p=0.5),
                      K.RandomGaussianNoise(std=0.02, p=0.5)]
        # same_on_frame: one parameter set per sample, shared by its T frames, different across
        # samples (kornia's VideoSequential; same_on_batch would share one set across the batch).
        self.train_transform = K.VideoSequential(*steps, data_format="BTCHW", same_on_frame=True)
        self.eval_transform = K.CenterCrop((crop, crop)) if crop is not None else nn.Identity()

    def forward(self, images: torch.Tensor, train: bool) -> torch.Tensor:
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must have shape (B, T, 3, H, W), got {tuple(images.shape)}")
        if images.dtype == torch.uint8:
            images = images.float().div_(255.0)
        if train:
            return self.train_transform(images).clamp_(0.0, 1.0)
        batch, frames = images.shape[:2]
        return self.eval_transform(images.flatten(0, 1)).unflatten(0, (batch, frames))
