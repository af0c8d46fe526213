"""ViPR window by window, with nothing reused: the naive per-window cost that streaming avoids.

For each window t-1 … t+2 this decodes nothing new but recomputes everything: three encoder
forwards (``APRModule.forward`` on the window's three frames), three flows (the window's pairs
in one backend call, :func:`vipr.flow.zones.window_zone_features`), the RPR and the PE. It is the
reference :mod:`benchmarks/latency.py` compares :class:`~vipr.inference.streaming.StreamingViPR`
against.
"""

from __future__ import annotations

import numpy as np
import torch

from vipr.data.augmentation import WindowAugmentation
from vipr.flow.backend import FlowBackend
from vipr.flow.preprocessing import FlowPreprocessing
from vipr.flow.zones import ZONES, window_zone_features
from vipr.data.images import resized_rgb
from vipr.inference.settings import InputSettings


class WindowViPR:
    """``estimate(four BGR frames)`` → pose of the window's frame t: ``p_t (1, 3)``, ``q_t (1, 4)``."""

    def __init__(self, apr, rpr, pe, settings: InputSettings, flow_backend: FlowBackend, *,
                 device: str | torch.device = "cpu"):
        self.apr, self.rpr, self.pe = apr.eval(), rpr.eval(), pe.eval()
        self.settings = settings
        self.device = torch.device(device)
        self.flow_backend = flow_backend
        self.flow_device = self.device if flow_backend.device_policy == "input" else torch.device("cpu")
        self.augmentation = WindowAugmentation(settings.crop)
        self.flow_preprocessing = FlowPreprocessing(settings.flow.short_side, settings.flow.crop)

    @torch.inference_mode()
    def estimate(self, frames: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        if len(frames) != 4:
            raise ValueError(f"a window has 4 frames (t-1, t, t+1, t+2), got {len(frames)}")
        images = torch.stack([resized_rgb(bgr, self.settings.short_side) for bgr in frames[:3]])[None]
        images = self.augmentation(images.to(self.device), train=False)
        p, q = self.apr(images)
        flow_frames = torch.stack([self.flow_preprocessing.apply(resized_rgb(bgr, self.settings.flow.short_side))
                                   for bgr in frames])[None].to(self.flow_device)
        zones = window_zone_features(self.flow_backend, flow_frames, ZONES, self.settings.flow.units)
        dp, dq = self.rpr(zones.to(self.device))
        return self.pe.estimate(p, q, dp, dq)
