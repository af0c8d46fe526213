"""OpenCV's DIS optical flow (Kroeger et al., Fast Optical Flow using Dense Inverse Search, ECCV 2016).

No weights and fast on one CPU core (docs/training.md, "RPR"): the default backend
when no FlowNet2-S checkpoint is configured (docs/design.md §4). It runs on grey images, so
the RGB frames are converted inside (OpenCV's RGB→grey weights 0.299, 0.587, 0.114).
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import torch

from vipr.core.errors import ConfigError
from vipr.flow.backend import FlowBackend

Preset = Literal["ultrafast", "fast", "medium"]

_PRESETS: dict[str, int] = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}

# Our option name → the OpenCV property (get<Name> / set<Name>). A preset sets all of them;
# an option given explicitly overrides the preset's value.
_PROPERTIES: dict[str, str] = {
    "finest_scale": "FinestScale",
    "patch_size": "PatchSize",
    "patch_stride": "PatchStride",
    "gradient_descent_iterations": "GradientDescentIterations",
    "variational_refinement_iterations": "VariationalRefinementIterations",
    "use_mean_normalization": "UseMeanNormalization",
    "use_spatial_propagation": "UseSpatialPropagation",
}


def to_grey_uint8(images: torch.Tensor) -> np.ndarray:
    """``(B, 3, H, W)`` RGB in [0, 255] (uint8 or float) → ``(B, H, W)`` uint8 grey, on the host."""
    # numpy, not torch, for the layout changes: torch's intra-op threads stall when the cores
    # are oversubscribed (tens of ms per call), and DIS itself is single-threaded anyway.
    rgb = images.detach().cpu().numpy().transpose(0, 2, 3, 1)
    if rgb.dtype != np.uint8:
        rgb = np.clip(np.rint(rgb.astype(np.float32)), 0, 255).astype(np.uint8)
    return np.stack([cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY) for frame in rgb])


class DisBackend(FlowBackend):
    """DIS flow on the CPU, frame pair by frame pair.

    Args:
        preset: OpenCV's ``ultrafast`` / ``fast`` / ``medium`` parameter set (speed against
            accuracy).
        finest_scale, patch_size, patch_stride, gradient_descent_iterations,
        variational_refinement_iterations, use_mean_normalization, use_spatial_propagation:
            override single DIS parameters of the preset (None keeps the preset's value).
    """

    name = "dis"
    device_policy = "cpu"

    def __init__(
        self,
        preset: Preset = "medium",
        *,
        finest_scale: int | None = None,
        patch_size: int | None = None,
        patch_stride: int | None = None,
        gradient_descent_iterations: int | None = None,
        variational_refinement_iterations: int | None = None,
        use_mean_normalization: bool | None = None,
        use_spatial_propagation: bool | None = None,
    ):
        if preset not in _PRESETS:
            raise ConfigError(f"dis preset {preset!r}: expected one of {', '.join(_PRESETS)}")
        self.preset = preset
        overrides = {
            "finest_scale": finest_scale,
            "patch_size": patch_size,
            "patch_stride": patch_stride,
            "gradient_descent_iterations": gradient_descent_iterations,
            "variational_refinement_iterations": variational_refinement_iterations,
            "use_mean_normalization": use_mean_normalization,
            "use_spatial_propagation": use_spatial_propagation,
        }
        self.overrides = {key: value for key, value in overrides.items() if value is not None}
        self._dis: cv2.DISOpticalFlow | None = None
        self._settings = self._read_settings(self._flow_object())

    def _flow_object(self) -> cv2.DISOpticalFlow:
        # Built lazily and per process: OpenCV objects do not pickle into DataLoader workers.
        if self._dis is None:
            dis = cv2.DISOpticalFlow_create(_PRESETS[self.preset])
            for key, value in self.overrides.items():
                getattr(dis, "set" + _PROPERTIES[key])(value)
            self._dis = dis
        return self._dis

    def _read_settings(self, dis: cv2.DISOpticalFlow) -> dict:
        # The effective values (preset plus overrides) and the OpenCV version, whose DIS
        # implementation is part of what produces the flow.
        values = {key: getattr(dis, "get" + prop)() for key, prop in _PROPERTIES.items()}
        values = {key: bool(value) if key.startswith("use_") else int(value) for key, value in values.items()}
        return {"preset": self.preset, **values, "opencv": cv2.__version__}

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_dis"] = None
        return state

    def settings(self) -> dict:
        return dict(self._settings)

    def compute(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        dis = self._flow_object()
        grey1, grey2 = to_grey_uint8(image1), to_grey_uint8(image2)
        # calc(I0, I1) gives the forward flow (H, W, 2): I0(y, x) ≈ I1(y + f[..., 1], x + f[..., 0]).
        flows = np.stack([dis.calc(first, second, None) for first, second in zip(grey1, grey2)])
        return torch.from_numpy(np.ascontiguousarray(flows.transpose(0, 3, 1, 2))).to(image1.device)
