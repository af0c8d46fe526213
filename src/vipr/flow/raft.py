"""torchvision's RAFT (Teed and Deng, ECCV 2020), small and large, with weights from a local file.

The network is built with ``weights=None`` (torchvision never downloads anything) and its state
dict is loaded from the path the user gives, e.g. torchvision's ``raft_small_C_T_V2-01064c6d.pth``
or ``raft_large_C_T_SKHT_V2-ff5fadd5.pth`` copied beside the data. Inside the backend:

* normalisation as torchvision's ``Raft_*_Weights.transforms()`` (``OpticalFlow`` preset):
  RGB [0, 255] → [0, 1] → ``(x - 0.5) / 0.5`` = [-1, 1];
* RAFT needs H and W divisible by 8, and at least 128 (its 4-level correlation pyramid halves
  the 1/8-resolution features three times): other sizes are padded by edge replication, split
  evenly between the two sides as the original ``InputPadder`` does, and the flow is cropped
  back. Padding (not resizing) keeps the flow in pixels of the input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F
from torchvision.models.optical_flow import raft_large, raft_small

from vipr.core.errors import ConfigError
from vipr.flow.backend import TorchFlowBackend, state_dict_sha256
from vipr.core.files import file_sha256
from vipr.core.weights import load_weights_file

Variant = Literal["small", "large"]

_BUILDERS = {"small": raft_small, "large": raft_large}
_FILES = {"small": "torchvision's raft_small_*.pth state dict", "large": "torchvision's raft_large_*.pth state dict"}
MULTIPLE = 8  # RAFT's feature encoders downsample 8×
MINIMUM = 128  # 8 × 16: the correlation pyramid needs 1/8-resolution features of at least 16


def pad_for_raft(images: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int, int, int]]:
    """Replicate-pad ``(B, C, H, W)`` to multiples of 8, at least 128; returns it and (left, right, top, bottom)."""
    height, width = images.shape[-2:]
    pad_h = max(MINIMUM, height + -height % MULTIPLE) - height
    pad_w = max(MINIMUM, width + -width % MULTIPLE) - width
    padding = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)
    if pad_h == 0 and pad_w == 0:
        return images, padding
    return F.pad(images, padding, mode="replicate"), padding


class RaftBackend(TorchFlowBackend):
    """RAFT on the inputs' device.

    Args:
        variant: ``"small"`` (1.0 M parameters) or ``"large"`` (5.3 M).
        weights: path to a local state dict of that variant.
        num_flow_updates: recurrent refinement iterations (torchvision's default 12).
        random_weights: torchvision's random initialisation instead of loading weights (tests and
            timing only: the flow is meaningless). ``weights`` must be None.

    Raises:
        ConfigError: no weights given (and not ``random_weights``), or the file does not load.
    """

    def __init__(self, variant: Variant, weights: str | Path | None = None, *, num_flow_updates: int = 12,
                 random_weights: bool = False):
        if variant not in _BUILDERS:
            raise ConfigError(f"raft variant {variant!r}: expected one of {', '.join(_BUILDERS)}")
        if num_flow_updates < 1:
            raise ConfigError(f"raft num_flow_updates must be >= 1, got {num_flow_updates}")
        self.variant = variant
        self.num_flow_updates = num_flow_updates
        self.network = _BUILDERS[variant](weights=None, progress=False).eval().requires_grad_(False)
        if random_weights:
            if weights is not None:
                raise ConfigError(f"{self.name}: give either weights or random_weights=True, not both")
            self._weights_sha256 = state_dict_sha256(self.network)
        elif weights is None:
            raise ConfigError(f"{self.name} needs weights: the path of a local {_FILES[variant]} "
                              "(nothing is downloaded); use flow backend 'dis' to run without weights")
        else:
            load_weights_file(self.network, weights, key="data.flow.weights", expected=_FILES[variant])
            self._weights_sha256 = file_sha256(Path(weights).expanduser())

    @property
    def name(self) -> str:  # type: ignore[override] - one class serves both registry names
        return f"raft_{self.variant}"

    def settings(self) -> dict:
        return {"num_flow_updates": self.num_flow_updates, "multiple": MULTIPLE, "minimum": MINIMUM, "padding": "replicate"}

    @torch.no_grad()  # not inference_mode: the flow may feed a network that trains
    def compute(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        network = self._network_on(image1.device)
        height, width = image1.shape[-2:]
        # torchvision's OpticalFlow preset: [0, 255] → [-1, 1].
        image1 = image1.float() / 127.5 - 1.0
        image2 = image2.float() / 127.5 - 1.0
        padded1, (left, _, top, _) = pad_for_raft(image1)
        padded2, _ = pad_for_raft(image2)
        flow = network(padded1, padded2, num_flow_updates=self.num_flow_updates)[-1]  # the last refinement
        return flow[:, :, top:top + height, left:left + width].contiguous()
