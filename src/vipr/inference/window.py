"""ViPR window by window, with nothing reused: the naive per-window cost that streaming avoids.

For each window t-1 … t+2 this decodes nothing new but recomputes everything: three encoder
forwards (``APRModule.forward`` on the window's three frames), three flows (the window's pairs
in one backend call, :func:`vipr.flow.zones.window_zone_features`), the RPR and the PE. A PE with
a context of K > 3 frames reads the centre predictions of the K windows around frame t; those
are recomputed too, each window from its own four frames. :class:`~vipr.inference.streaming.StreamingViPR`
is tested against it (tests/inference/test_inference.py) and timed against it (benchmarks/latency.py).
"""

from __future__ import annotations

import numpy as np
import torch

from vipr.data.augmentation import WindowAugmentation
from vipr.core.images import resized_rgb
from vipr.data.records import CENTRE
from vipr.flow.backend import FlowBackend
from vipr.flow.preprocessing import FlowPreprocessing
from vipr.flow.zones import window_zone_features
from vipr.inference.settings import InputSettings


class WindowViPR:
    """``estimate(frames)`` → pose of frame t: ``p_t (1, 3)``, ``q_t (1, 4)``.

    ``frames`` are the K + 3 BGR frames t - K//2 - 1 … t + K//2 + 2 for a PE context of K frames
    (the paper's K = 3: the window t-1 … t+2 itself).
    """

    def __init__(self, apr, rpr, pe, settings: InputSettings, flow_backend: FlowBackend, *,
                 device: str | torch.device = "cpu"):
        self.apr, self.rpr, self.pe = apr.eval(), rpr.eval(), pe.eval()
        self.settings = settings
        self.context = int(getattr(getattr(pe, "hparams", None), "context", 3))
        self.device = torch.device(device)
        self.flow_backend = flow_backend
        self.flow_device = self.device if flow_backend.device_policy == "input" else torch.device("cpu")
        self.augmentation = WindowAugmentation(settings.crop)
        self.flow_preprocessing = FlowPreprocessing(settings.flow.short_side, settings.flow.crop)

    @torch.inference_mode()
    def predictions(self, frames: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """APR and RPR on one window of four BGR frames: ``p (1, 3, 3)``, ``q (1, 3, 4)``, ``Δp``, ``Δq``."""
        if len(frames) != 4:
            raise ValueError(f"a window has 4 frames (t-1, t, t+1, t+2), got {len(frames)}")
        images = torch.stack([resized_rgb(bgr, self.settings.short_side) for bgr in frames[:3]])[None]
        images = self.augmentation(images.to(self.device), train=False)
        p, q = self.apr(images)
        flow_frames = torch.stack([self.flow_preprocessing.apply(resized_rgb(bgr, self.settings.flow.short_side))
                                   for bgr in frames])[None].to(self.flow_device)
        zones = window_zone_features(self.flow_backend, flow_frames, self.settings.flow.zones,
                                     self.settings.flow.units)
        dp, dq = self.rpr(zones.to(self.device))
        return p, q, dp, dq

    @torch.inference_mode()
    def estimate(self, frames: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        if len(frames) != self.context + 3:
            raise ValueError(f"a PE context of {self.context} frames needs {self.context + 3} frames "
                             f"(its windows' t-1 … t+2), got {len(frames)}")
        if self.context == 3:
            return self.pe.estimate(*self.predictions(frames))
        windows = [self.predictions(frames[start:start + 4]) for start in range(self.context)]
        p, q, dp, dq = (torch.stack([window[part][:, CENTRE] for window in windows], dim=1) for part in range(4))
        return self.pe.estimate(p, q, dp, dq)
