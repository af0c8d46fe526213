"""The interface every optical-flow backend implements (docs/design.md §4).

Conventions, shared by all backends:

* Input: two batches of frames ``image1``, ``image2`` of shape ``(B, 3, H, W)``, **RGB with
  values in [0, 255]**, dtype uint8 or floating point (float values are taken as they are, not
  rescaled: a float image in [0, 1] is wrong input). Both have the same shape and device.
* Output: ``flow (B, 2, H, W)`` float32 in pixels of the input resolution, on the inputs'
  device. It is the forward flow from ``image1`` to ``image2``: the scene point at pixel
  ``(u, v)`` of image1 (u = column, v = row) is at ``(u + flow[0, v, u], v + flow[1, v, u])`` in
  image2 — channel 0 is Δu (x, right), channel 1 is Δv (y, down), the layout of
  :func:`vipr.core.camera.flow_from_depth`.
* :meth:`FlowBackend.identity` lists everything that changes the output (backend name, a hash
  of the weights, settings); the flow cache builds its keys from it.
* :attr:`FlowBackend.device_policy` says where a backend computes: ``"cpu"`` backends (OpenCV)
  copy the frames to host memory and run in DataLoader workers; ``"input"`` backends (torch
  networks) run on whatever device the frames are on: the DataModule fills the cache with them
  on the trainer's device before the first epoch (their network follows the inputs, see
  :meth:`TorchFlowBackend.to`).
"""

from __future__ import annotations

import abc
import hashlib
from typing import Any, ClassVar, Literal

import torch
from torch import nn

DevicePolicy = Literal["cpu", "input"]


def check_image_pair(image1: torch.Tensor, image2: torch.Tensor) -> None:
    """Raise ValueError unless both are ``(B, 3, H, W)`` tensors of one shape, dtype and device."""
    for name, image in (("image1", image1), ("image2", image2)):
        if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"{name} must be an RGB batch of shape (B, 3, H, W), got {shape}")
        if image.dtype != torch.uint8 and not image.is_floating_point():
            raise ValueError(f"{name} must be uint8 or floating point RGB in [0, 255], got {image.dtype}")
    if image1.shape != image2.shape:
        raise ValueError(f"image1 {tuple(image1.shape)} and image2 {tuple(image2.shape)} must have the same shape")
    if image1.device != image2.device:
        raise ValueError(f"image1 ({image1.device}) and image2 ({image2.device}) must be on the same device")


class FlowBackend(abc.ABC):
    """``backend(image1, image2) -> flow (B, 2, H, W)`` float32 pixels, see the module docstring."""

    #: Registry name, also the first item of :meth:`identity`.
    name: ClassVar[str]
    #: ``"cpu"``: computes on the host (DataLoader workers); ``"input"``: on the inputs' device.
    device_policy: ClassVar[DevicePolicy]

    def __call__(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        check_image_pair(image1, image2)
        return self.compute(image1, image2)

    @abc.abstractmethod
    def compute(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        """The flow of already-checked inputs; backends implement this, callers use ``__call__``."""

    @abc.abstractmethod
    def settings(self) -> dict[str, Any]:
        """Every option that changes the output, as plain JSON values (weights excluded)."""

    def weights_sha256(self) -> str | None:
        """sha256 hex of the weights the backend computes with; None for backends without any."""
        return None

    def identity(self) -> dict[str, Any]:
        """``{"backend", "weights_sha256", "settings"}``: what a cached result depends on."""
        return {"backend": self.name, "weights_sha256": self.weights_sha256(), "settings": self.settings()}

    def to(self, device: torch.device | str) -> "FlowBackend":
        """Move the backend's network to ``device`` (no-op for CPU backends); returns ``self``."""
        return self

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.settings()})"


def state_dict_sha256(network: nn.Module) -> str:
    """sha256 over a network's parameter names, shapes and values (for weights not read from a file)."""
    digest = hashlib.sha256()
    for key, tensor in network.state_dict().items():
        digest.update(f"{key}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


class TorchFlowBackend(FlowBackend):
    """A backend around an ``nn.Module`` in eval mode that runs on the inputs' device.

    Subclasses set ``self.network`` and ``self._weights_sha256`` (the weights file's hash, or
    :func:`state_dict_sha256` of random weights) and implement :meth:`compute`.
    """

    device_policy = "input"
    network: nn.Module
    _weights_sha256: str

    def weights_sha256(self) -> str:
        return self._weights_sha256

    def to(self, device: torch.device | str) -> "TorchFlowBackend":
        self.network.to(device)
        return self

    def _network_on(self, device: torch.device) -> nn.Module:
        # The network follows the inputs, so one backend object serves the CPU and an accelerator
        # alike; moving is a no-op once it is there.
        parameter = next(self.network.parameters())
        if parameter.device != device:
            self.network.to(device)
        return self.network
