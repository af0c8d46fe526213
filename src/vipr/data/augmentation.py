"""On-device augmentation and crops of APR input windows (kornia), one code path for CPU and GPU.

Training: a random resized crop and colour jitter whose random parameters are the same for all
frames of one sample (so the frames of a window stay consistent, as camera images of one
moment would) and differ across samples. Evaluation: a centre crop.
"""

from __future__ import annotations

import kornia.augmentation as K
import torch
from torch import nn


class WindowAugmentation(nn.Module):
    """``(B, T, 3, H, W)`` uint8 or float in [0, 1] → ``(B, T, 3, crop, crop)`` float in [0, 1].

    Args:
        crop: side of the square crop (paper: 224).
        scale: range of the crop's area as a fraction of the image (training).
        ratio: range of the crop's aspect ratio before it is resized to a square (training).
        brightness, contrast, saturation, hue: colour jitter strengths (training); 0 disables.
    """

    def __init__(
        self,
        crop: int = 224,
        scale: tuple[float, float] = (0.6, 1.0),
        ratio: tuple[float, float] = (0.75, 1.333),
        brightness: float = 0.3,
        contrast: float = 0.3,
        saturation: float = 0.3,
        hue: float = 0.02,
    ):
        super().__init__()
        self.crop = crop
        steps = [K.RandomResizedCrop((crop, crop), scale=scale, ratio=ratio)]
        if max(brightness, contrast, saturation, hue) > 0:
            steps.append(K.ColorJitter(brightness, contrast, saturation, hue, p=1.0))
        # same_on_frame: one parameter set per sample, shared by its T frames (NOTES.md, kornia).
        self.train_transform = K.VideoSequential(*steps, data_format="BTCHW", same_on_frame=True)
        self.eval_transform = K.CenterCrop((crop, crop))

    def forward(self, images: torch.Tensor, train: bool) -> torch.Tensor:
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must have shape (B, T, 3, H, W), got {tuple(images.shape)}")
        if images.dtype == torch.uint8:
            images = images.float().div_(255.0)
        if train:
            return self.train_transform(images)
        batch, frames = images.shape[:2]
        return self.eval_transform(images.flatten(0, 1)).view(batch, frames, 3, self.crop, self.crop)
