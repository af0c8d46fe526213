"""A rig of 1-4 pinhole cameras on a moving body (paper §4.1: an apparatus at 1.7 m, a forklift at 2.26 m).

Every camera of a rig has the same intrinsics (one horizontal field of view per scene, so one
``intrinsics.json``) and looks horizontally, turned by its yaw offset about the body's vertical
axis, and sits ``mount_radius_m`` out from the body's centre in its viewing direction. Each
camera is written as its own camera stream (its own ``seq-XX`` folder).

Frames: body x forward, y left, z up; camera (OpenCV) x right, y down, z forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from vipr.core.camera import Intrinsics

__all__ = ["Rig", "BODY_TO_CAMERA_AXES"]

# Columns: the camera's x (right), y (down) and z (forward) axes in body coordinates.
BODY_TO_CAMERA_AXES = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64)


@dataclass(frozen=True)
class Rig:
    """Cameras on a body.

    Attributes:
        height_m: height of the cameras above the floor (1.7 apparatus, 2.26 forklift).
        yaw_offsets_deg: one entry per camera, its viewing direction relative to the body's
            forward axis, counter-clockwise seen from above (90 looks left).
        horizontal_fov_deg: horizontal field of view of every camera.
        mount_radius_m: distance of each camera from the body's vertical axis.
    """

    height_m: float = 1.7
    yaw_offsets_deg: tuple[float, ...] = (0.0,)
    horizontal_fov_deg: float = 60.0
    mount_radius_m: float = 0.1

    def __post_init__(self) -> None:
        if not 1 <= len(self.yaw_offsets_deg) <= 8:  # industry1: eight cameras (paper §4.1)
            raise ValueError(f"a rig has 1 to 8 cameras, got {len(self.yaw_offsets_deg)}")
        if not 10.0 <= self.horizontal_fov_deg <= 150.0:
            raise ValueError(f"horizontal_fov_deg must be within 10-150 for a pinhole camera, got {self.horizontal_fov_deg}")

    @property
    def cameras(self) -> list[str]:
        """Camera names ``cam0``, ``cam1``, …"""
        return [f"cam{index}" for index in range(len(self.yaw_offsets_deg))]

    def intrinsics(self, width: int, height: int) -> Intrinsics:
        """Square-pixel intrinsics with the rig's horizontal FoV, principal point at the image centre."""
        focal = (width / 2) / math.tan(math.radians(self.horizontal_fov_deg) / 2)
        return Intrinsics(fx=focal, fy=focal, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)

    def mounts(self) -> torch.Tensor:
        """Camera-to-body transforms ``(C, 4, 4)`` float64."""
        mounts = []
        for offset in self.yaw_offsets_deg:
            angle = math.radians(offset)
            c, s = math.cos(angle), math.sin(angle)
            yaw = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
            mount = torch.eye(4, dtype=torch.float64)
            mount[:3, :3] = yaw @ BODY_TO_CAMERA_AXES
            mount[:3, 3] = torch.tensor([c * self.mount_radius_m, s * self.mount_radius_m, 0.0], dtype=torch.float64)
            mounts.append(mount)
        return torch.stack(mounts)

    def camera_poses(self, body_poses: torch.Tensor) -> torch.Tensor:
        """Camera-to-world poses ``(C, N, 4, 4)`` of every camera from body-to-world ``(N, 4, 4)``."""
        return body_poses[None] @ self.mounts()[:, None]
