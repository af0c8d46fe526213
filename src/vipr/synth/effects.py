"""Per-sequence image effects, applied after rendering so that depth and poses stay exact.

Paper §4.1 lists what makes the Industry dataset hard beyond geometry: light changes (artificial
and natural light), motion blur from dynamic ego-motion (the forklift of Scenario #3) and
volatile objects. Volatile objects are geometry (scene.py); the others are here:

* lighting: a global gain, a colour temperature (warm/cold white balance) and a linear
  brightness gradient across the image (sunlight through one side);
* motion blur: the average of the frame resampled along the camera motion during the exposure,
  ``B(p) = mean_k I(p - f_k(p))`` with ``f_k`` the flow from the frame's pose to the pose at
  sub-exposure time ``k`` (camera.flow_from_depth) — exact for a static scene up to occlusions
  and to first order in the flow;
* sensor noise: additive Gaussian noise in 8-bit grey levels, seeded per frame.

Images are ``(B, 3, H, W)`` float32 RGB in ``[0, 1]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from vipr.core.camera import backproject, pixel_grid, project, relative_transform, transform_points

__all__ = ["Effects", "apply_lighting", "motion_blur", "add_noise", "to_uint8"]


@dataclass(frozen=True)
class Effects:
    """What one sequence gets on top of the exact render.

    Attributes:
        gain: global brightness factor (1 = unchanged).
        colour_temperature: white balance, -1 (cold, bluish) … +1 (warm, orange).
        gradient: relative brightness change from one image border to the other
            (0.3: one side 15 % darker, the other 15 % brighter).
        gradient_angle_deg: direction of the gradient in the image (0 = left to right).
        exposure_s: shutter time for motion blur; 0 turns blur off.
        blur_samples: sub-exposure samples averaged for motion blur.
        noise_sigma: standard deviation of Gaussian sensor noise in 8-bit grey levels.
        volatile: the sequence sees the scene's volatile objects (test sequences only).
    """

    gain: float = 1.0
    colour_temperature: float = 0.0
    gradient: float = 0.0
    gradient_angle_deg: float = 0.0
    exposure_s: float = 0.0
    blur_samples: int = 5
    noise_sigma: float = 0.0
    volatile: bool = False

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def apply_lighting(colour: torch.Tensor, effects: Effects) -> torch.Tensor:
    """Gain, colour temperature and image-space gradient; ``(B, 3, H, W)`` in, same out (unclamped)."""
    height, width = colour.shape[-2:]
    t = effects.colour_temperature
    balance = torch.tensor([1.0 + 0.12 * t, 1.0, 1.0 - 0.12 * t], dtype=colour.dtype, device=colour.device)
    factor = effects.gain * balance[:, None, None]
    if effects.gradient:
        u, v = pixel_grid(height, width, dtype=colour.dtype, device=colour.device)
        angle = math.radians(effects.gradient_angle_deg)
        # Position along the gradient direction, -0.5 … 0.5 across the image.
        along = (u / max(width - 1, 1) - 0.5) * math.cos(angle) + (v / max(height - 1, 1) - 0.5) * math.sin(angle)
        factor = factor * (1.0 + effects.gradient * along)[None]
    return colour * factor


def motion_blur(colour: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, poses: torch.Tensor,
                exposure_poses: torch.Tensor, far_m: float = 40.0) -> torch.Tensor:
    """Blur frames along the camera motion during their exposure.

    Args:
        colour: ``(B, 3, H, W)`` sharp frames.
        depth: ``(B, H, W)`` their z-depth; invalid pixels (0) are treated as ``far_m`` away, so
            the sky still blurs with rotation.
        K: ``(3, 3)`` camera matrix.
        poses: ``(B, 4, 4)`` camera-to-world poses of the frames (mid-exposure).
        exposure_poses: ``(S, B, 4, 4)`` poses at S instants spread over the exposure.

    Returns:
        ``(B, 3, H, W)`` blurred frames.
    """
    height, width = colour.shape[-2:]
    filled = torch.where(depth > 0, depth, torch.full_like(depth, far_m))
    grid = pixel_grid(height, width, dtype=colour.dtype, device=colour.device)
    total = torch.zeros_like(colour)
    points = backproject(filled, K.expand(depth.shape[0], 3, 3))
    for instant in exposure_poses:
        # Flow to the instant, not masked at the image border (unlike camera.flow_from_depth)
        # so that border pixels blur too.
        uv, z = project(transform_points(relative_transform(poses, instant), points), K.expand(depth.shape[0], 3, 3))
        flow = torch.where((z > 1e-3)[..., None], uv - grid.permute(1, 2, 0)[None], torch.zeros_like(uv))
        # The pixel p sees at instant k what the sharp frame shows at about p - f_k(p).
        source = grid[None] - flow.permute(0, 3, 1, 2).to(colour.dtype)
        normalised = torch.stack(
            (2.0 * source[:, 0] / max(width - 1, 1) - 1.0, 2.0 * source[:, 1] / max(height - 1, 1) - 1.0), dim=-1
        )
        total = total + F.grid_sample(colour, normalised, mode="bilinear", padding_mode="border", align_corners=True)
    return total / exposure_poses.shape[0]


def add_noise(colour: torch.Tensor, sigma_levels: float, generator: torch.Generator) -> torch.Tensor:
    """Add Gaussian noise of ``sigma_levels`` / 255 to ``colour``, drawn from ``generator``."""
    if sigma_levels <= 0:
        return colour
    noise = torch.randn(colour.shape, generator=generator, dtype=colour.dtype)
    return colour + noise.to(colour.device) * (sigma_levels / 255.0)


def to_uint8(colour: torch.Tensor) -> torch.Tensor:
    """Quantise ``[0, 1]`` images to uint8 (clamped, rounded), same shape."""
    return (colour.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
