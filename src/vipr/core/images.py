"""Decoding frames from disk into tensors (the only place that opens colour images)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from vipr.core.errors import DataError

# OpenCV's own threads fight DataLoader workers for the same cores.
cv2.setNumThreads(1)


def resize_shape(height: int, width: int, short_side: int) -> tuple[int, int]:
    """``(H, W)`` with the shorter side scaled to ``short_side``, aspect ratio kept."""
    scale = short_side / min(height, width)
    return max(1, round(height * scale)), max(1, round(width * scale))


def decode_bgr(path: str | Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR of an image file, as OpenCV decodes it.

    Raises:
        DataError: the file is missing, empty or not a decodable image.
    """
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    if data is None:
        raise DataError(f"{path}: image file is missing")
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise DataError(f"{path}: not a decodable image ({data.size} bytes)")
    return image


def resized_rgb(bgr: np.ndarray, short_side: int | None) -> torch.Tensor:
    """``(3, H', W')`` uint8 RGB with the shorter side resized to ``short_side`` (area filter; None
    keeps the size)."""
    image = bgr
    if short_side is not None:
        height, width = resize_shape(*image.shape[:2], short_side)
        if (height, width) != image.shape[:2]:
            image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def load_rgb(path: Path, short_side: int | None = None) -> torch.Tensor:
    """Read an image as a ``(3, H, W)`` uint8 RGB tensor, optionally resized (area filter)
    so that its shorter side is ``short_side``: :func:`decode_bgr` then :func:`resized_rgb`
    (streaming inference uses the same two steps on camera frames).

    Raises:
        DataError: the file is missing, empty or not a decodable image.
    """
    return resized_rgb(decode_bgr(path), short_side)
