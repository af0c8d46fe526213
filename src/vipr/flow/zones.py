"""Zone features: the RPR network's input (paper §3.2).

The paper splits each flow field into 16×16 zones and takes the mean of u and of v in each,
"reshaped to 2 × 256" per frame pair and concatenated to 3 × 512 for the three pairs
(t-1, t), (t, t+1), (t+1, t+2) of a window, because LSTMs struggle with the raw 224×224 field.

Layout of one pair's feature vector (pinned by tests/flow/test_flow.py)::

    features[0 : Z²]     mean u (Δx, right) of zone (row r, column c) at index r·Z + c
    features[Z² : 2·Z²]  mean v (Δy, down), same order

i.e. ``zone_means(flow).reshape(B, 2 * Z * Z)``: all u zones row-major, then all v zones.

Zone means are exact area means: zone ``r`` covers rows ``[r·H/Z, (r+1)·H/Z)`` and a pixel
straddling a zone border counts in both zones with the fraction of it that lies in each (as
``cv2.resize(…, INTER_AREA)``). When Z divides H and W this is ``adaptive_avg_pool2d``;
otherwise adaptive pooling would use overlapping whole-pixel bins of unequal weight.

Units: flow in pixels grows with the image size, so the same camera motion gives other
features at 160×120 than at 224×224. ``units="pixels"`` (the default) keeps the paper's
features: it computes flow on 224×224 centre crops, so within a run all frames share one size.
``units="fraction"`` divides u by W and v by H (flow as a fraction of the image width and
height), comparable across image sizes, for data mixing cameras or resolutions.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import torch

from vipr.flow.backend import FlowBackend

ZONES = 16  # paper §3.2: 16 × 16 zones
PAIRS = 3  # pairs of a 4-frame window
Units = Literal["pixels", "fraction"]
UNITS: tuple[str, ...] = ("pixels", "fraction")


def feature_size(zones: int = ZONES) -> int:
    """Features per frame pair: ``2 · zones²`` (512 for the paper's 16 × 16 zones)."""
    return 2 * zones * zones


@lru_cache(maxsize=64)
def _area_weights(size: int, zones: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    edges = torch.arange(zones + 1, dtype=torch.float64) * (size / zones)
    pixels = torch.arange(size, dtype=torch.float64)
    overlap = torch.minimum(pixels[None] + 1, edges[1:, None]) - torch.maximum(pixels[None], edges[:-1, None])
    return (overlap.clamp(min=0.0) / (size / zones)).to(dtype=dtype, device=device)


def zone_weights(size: int, zones: int, *, dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None) -> torch.Tensor:
    """``(zones, size)`` averaging weights: row i holds the share of each pixel in zone i.

    Zone i spans ``[i·size/zones, (i+1)·size/zones)``; a pixel ``[p, p+1)`` contributes its
    overlap with the zone divided by the zone's length, so each row sums to 1. Computed once
    per (size, zones, dtype, device), in float64 before the cast.
    """
    if size < 1 or zones < 1:
        raise ValueError(f"size and zones must be positive, got size={size}, zones={zones}")
    return _area_weights(size, zones, dtype, torch.device(device) if device is not None else torch.device("cpu"))


def zone_means(flow: torch.Tensor, zones: int = ZONES) -> torch.Tensor:
    """``flow (B, 2, H, W)`` → ``(B, 2, zones, zones)``: exact area means of u and v per zone."""
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(f"flow must have shape (B, 2, H, W), got {tuple(flow.shape)}")
    if not flow.is_floating_point():
        raise ValueError(f"flow must be floating point, got {flow.dtype}")
    height, width = flow.shape[-2:]
    rows = zone_weights(height, zones, dtype=flow.dtype, device=flow.device)
    columns = zone_weights(width, zones, dtype=flow.dtype, device=flow.device)
    return rows @ flow @ columns.T  # (Z, H) @ (B, 2, H, W) @ (W, Z) → (B, 2, Z, Z)


def zone_features(flow: torch.Tensor, zones: int = ZONES, units: Units = "pixels") -> torch.Tensor:
    """``flow (B, 2, H, W)`` in pixels → zone features ``(B, 2·zones²)`` float32.

    Layout: all u zone means row-major, then all v zone means (module docstring). With
    ``units="fraction"`` u is divided by W and v by H.
    """
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    means = zone_means(flow.float(), zones)
    if units == "fraction":
        height, width = flow.shape[-2:]
        means = means / torch.tensor([width, height], dtype=means.dtype, device=means.device).view(1, 2, 1, 1)
    return means.reshape(flow.shape[0], feature_size(zones))


def window_pairs(frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``frames (B, 4, 3, H, W)`` → first and second frames of the pairs (t-1,t), (t,t+1), (t+1,t+2),
    each ``(B·3, 3, H, W)`` ordered sample by sample (sample b's pairs at rows 3b, 3b+1, 3b+2)."""
    if frames.dim() != 5 or frames.shape[1] != PAIRS + 1 or frames.shape[2] != 3:
        raise ValueError(f"frames must have shape (B, 4, 3, H, W), got {tuple(frames.shape)}")
    first = frames[:, :-1].reshape(-1, *frames.shape[2:])
    second = frames[:, 1:].reshape(-1, *frames.shape[2:])
    return first, second


def window_zone_features(backend: FlowBackend, frames: torch.Tensor, zones: int = ZONES,
                         units: Units = "pixels") -> torch.Tensor:
    """Zone features of a window's three pairs: ``frames (B, 4, 3, H, W)`` → ``(B, 3, 2·zones²)``.

    The frames are RGB in [0, 255] as every backend takes them; all 3·B pairs go through the
    backend in one call (one batch on the accelerator for torch backends).
    """
    first, second = window_pairs(frames)
    features = zone_features(backend(first, second), zones, units)
    return features.reshape(frames.shape[0], PAIRS, feature_size(zones))
