"""How frames on disk become a flow backend's input, and flow for pairs of image files.

The paper computes flow on centre-cropped frames (§3, Fig. 2: "center cropped"); our default
follows the DataModule: shorter side resized to 256 (area filter), then a centre crop of
224 × 224. A :class:`FlowPreprocessing` is deterministic, so it is part of the flow cache key
(:meth:`FlowPreprocessing.to_dict`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from vipr.core.images import load_rgb
from vipr.core.errors import ConfigError, DataError
from vipr.flow.backend import FlowBackend

ImagePair = tuple[str | Path, str | Path]


@dataclass(frozen=True)
class FlowPreprocessing:
    """Resize the shorter side to ``short_side`` (None: keep), then centre-crop ``crop × crop`` (None: keep).

    The crop's top-left corner is ``((H - crop) // 2, (W - crop) // 2)`` of the resized image.
    """

    short_side: int | None = 256
    crop: int | None = 224

    def __post_init__(self):
        for name in ("short_side", "crop"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"flow preprocessing {name} must be a positive number of pixels, got {value}")
        if self.short_side is not None and self.crop is not None and self.crop > self.short_side:
            raise ConfigError(f"flow preprocessing crop ({self.crop}) must not exceed short_side ({self.short_side})")

    def to_dict(self) -> dict:
        """Plain values for the cache key; ``reader`` names the decoder and resize filter.

        The name is the decoder's module path when the first caches were written
        (vipr.data.images, now :mod:`vipr.core.images`): an identifier of the same decoding,
        kept so that flow caches stay valid."""
        return {"reader": "vipr.data.images.load_rgb/area", "short_side": self.short_side, "crop": self.crop}

    def apply(self, image: torch.Tensor, path: str | Path = "image") -> torch.Tensor:
        """Centre-crop an already resized ``(3, H, W)`` frame (``path`` only names it in errors)."""
        if self.crop is None:
            return image
        height, width = image.shape[-2:]
        if height < self.crop or width < self.crop:
            raise DataError(f"{path}: {width}×{height} after resizing is smaller than the flow crop {self.crop}")
        top, left = (height - self.crop) // 2, (width - self.crop) // 2
        return image[..., top:top + self.crop, left:left + self.crop]

    def load(self, path: str | Path) -> torch.Tensor:
        """Read ``path`` as the backend input: ``(3, h, w)`` uint8 RGB."""
        return self.apply(load_rgb(Path(path), self.short_side), path)


def flow_from_files(backend: FlowBackend, pairs: Sequence[ImagePair], preprocessing: FlowPreprocessing,
                    device: torch.device | str = "cpu") -> torch.Tensor:
    """Flow of each image pair: ``(N, 2, h, w)`` float32 pixels of the preprocessed frames.

    Each file is decoded once even when it appears in several pairs (consecutive pairs share a
    frame). The frames go to ``device`` for backends that run on the inputs' device and stay
    on the CPU for CPU backends; the flow is returned on that device.

    Raises:
        DataError: a file is missing or not an image, or the frames differ in size.
    """
    if not pairs:
        raise ValueError("flow_from_files needs at least one pair")
    frames: dict[str, torch.Tensor] = {}
    for pair in pairs:
        for path in pair:
            if str(path) not in frames:
                frames[str(path)] = preprocessing.load(path)
    sizes = {tuple(frame.shape) for frame in frames.values()}
    if len(sizes) > 1:
        raise DataError(f"flow needs frames of one size, got {sorted(sizes)} for {len(frames)} files "
                        "(set a flow crop so that all frames share one size)")
    target = torch.device(device) if backend.device_policy == "input" else torch.device("cpu")
    first = torch.stack([frames[str(a)] for a, _ in pairs]).to(target)
    second = torch.stack([frames[str(b)] for _, b in pairs]).to(target)
    return backend(first, second)
