"""Pinhole camera helpers in pure torch: pixel grids, back-projection, projection, flow, warping.

Conventions (docs/design.md §2), used by every function here:

* Camera axes are OpenCV's: x right, y down, z forward (the optical axis).
* A pixel ``(u, v)`` is ``(fx·x/z + cx, fy·y/z + cy)``: ``u`` is the column, ``v`` the row, and
  pixel centres lie at integer coordinates, so the image spans ``u ∈ [0, W-1]``, ``v ∈ [0, H-1]``
  from first to last pixel centre.
* Depth is z-depth (the z coordinate of the point in the camera frame) in metres, as in the
  7-Scenes depth images; ``0`` means invalid (no measurement, sky, beyond range).
* Poses are camera-to-world homogeneous matrices ``(4, 4)``: ``X_world = T @ X_camera``.
* Flow from frame t to frame t+1 is the pixel displacement ``(Δu, Δv)`` of the scene point seen at
  each pixel of frame t, shape ``(2, H, W)`` with channel 0 = Δu and channel 1 = Δv, the layout
  the flow backends use (docs/design.md §4).

The heavy tensors keep the dtype of the depth map; the relative pose between two frames is
composed in float64 first, because camera-to-world matrices of a large scene carry translations
of tens of metres and float32 would lose millimetres there. No numpy, so everything runs on any
device.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from vipr.core.errors import DataError

__all__ = [
    "Intrinsics",
    "pixel_grid",
    "backproject",
    "project",
    "transform_points",
    "relative_transform",
    "flow_from_depth",
    "warp",
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; pixel centres at integer coordinates (docs/design.md §2)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def seven_scenes(cls) -> "Intrinsics":
        """The released 7-Scenes colour camera: fx = fy = 525, cx = 320, cy = 240, 640×480."""
        return cls(fx=525.0, fy=525.0, cx=320.0, cy=240.0, width=640, height=480)

    @classmethod
    def from_json(cls, path: Path) -> "Intrinsics":
        """Read ``{"fx", "fy", "cx", "cy", "width", "height"}`` from ``path``."""
        try:
            values = json.loads(Path(path).read_text())
            return cls(
                fx=float(values["fx"]),
                fy=float(values["fy"]),
                cx=float(values["cx"]),
                cy=float(values["cy"]),
                width=int(values["width"]),
                height=int(values["height"]),
            )
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise DataError(
                f"{path}: expected JSON with numeric fx, fy, cx, cy, width, height ({error})"
            ) from None

    def to_json(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The 3×3 camera matrix K."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype
        )

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera resized to ``width × height`` (pixel centres kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )


def _check_matrix(matrix: torch.Tensor, size: int, name: str) -> None:
    if matrix.dim() < 2 or matrix.shape[-2:] != (size, size):
        raise ValueError(f"{name} must have shape (*, {size}, {size}), got {tuple(matrix.shape)}")


def _check_depth(depth: torch.Tensor) -> None:
    if depth.dim() not in (2, 3):
        raise ValueError(f"depth must have shape (H, W) or (B, H, W), got {tuple(depth.shape)}")


def pixel_grid(
    height: int,
    width: int,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Pixel-centre coordinates of an image, shape ``(2, H, W)``.

    Channel 0 is ``u`` (the column index, ``0 … W-1``) and channel 1 is ``v`` (the row index,
    ``0 … H-1``): ``grid[:, v, u] == (u, v)``.
    """
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got {height}×{width}")
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack((u, v), dim=0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame points of every pixel from its z-depth.

    Args:
        depth: z-depth in metres, ``(H, W)`` or ``(B, H, W)``; invalid pixels (0) give the camera
            centre ``(0, 0, 0)``.
        K: camera matrix ``(3, 3)``, or ``(B, 3, 3)`` for batched depth.

    Returns:
        Points ``(H, W, 3)`` or ``(B, H, W, 3)`` in the camera frame (x right, y down, z forward):
        ``x = (u - cx)·z/fx``, ``y = (v - cy)·z/fy``, ``z = depth``.
    """
    _check_depth(depth)
    _check_matrix(K, 3, "K")
    batched = depth.dim() == 3
    depth_b = depth if batched else depth[None]
    K_b = K.to(depth.dtype)
    if K_b.dim() == 2:
        K_b = K_b.expand(depth_b.shape[0], 3, 3)
    if K_b.shape[0] != depth_b.shape[0]:
        raise ValueError(f"K has batch size {K_b.shape[0]} but depth has {depth_b.shape[0]}")
    height, width = depth_b.shape[-2:]
    u, v = pixel_grid(height, width, dtype=depth.dtype, device=depth.device)
    fx, fy = K_b[:, 0, 0, None, None], K_b[:, 1, 1, None, None]
    cx, cy = K_b[:, 0, 2, None, None], K_b[:, 1, 2, None, None]
    x = (u - cx) / fx * depth_b
    y = (v - cy) / fy * depth_b
    points = torch.stack((x, y, depth_b), dim=-1)
    return points if batched else points[0]


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates of camera-frame points.

    Args:
        points: ``(*, 3)`` in the camera frame (x right, y down, z forward).
        K: camera matrix ``(3, 3)`` (shared), or ``(B, 3, 3)`` where ``points`` is
            ``(B, ..., 3)``.
        eps: points with ``z <= eps`` are behind the camera; their pixel coordinates are
            computed with ``z`` clamped to ``eps`` (finite but meaningless) and they are
            reported by ``z``.

    Returns:
        ``uv (*, 2)`` = ``(fx·x/z + cx, fy·y/z + cy)`` and ``z (*)``, the depth in this camera.
    """
    if points.shape[-1] != 3:
        raise ValueError(f"points must have shape (*, 3), got {tuple(points.shape)}")
    _check_matrix(K, 3, "K")
    K = K.to(points.dtype)
    if K.dim() == 3:
        # One matrix per batch element: broadcast over the middle dimensions.
        K = K.reshape(K.shape[0], *([1] * (points.dim() - 2)), 3, 3)
    x, y, z = points.unbind(-1)
    z_safe = z.clamp_min(eps)
    u = K[..., 0, 0] * x / z_safe + K[..., 0, 2]
    v = K[..., 1, 1] * y / z_safe + K[..., 1, 2]
    return torch.stack((u, v), dim=-1), z


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply homogeneous transforms ``T (4, 4)`` or ``(B, 4, 4)`` to points ``(..., 3)``.

    With ``T`` batched, ``points`` must be ``(B, ..., 3)``. Computes ``R @ X + t`` in the
    dtype of ``points``.
    """
    _check_matrix(T, 4, "T")
    if points.shape[-1] != 3:
        raise ValueError(f"points must have shape (*, 3), got {tuple(points.shape)}")
    T = T.to(points.dtype)
    if T.dim() == 3:
        T = T.reshape(T.shape[0], *([1] * (points.dim() - 2)), 4, 4)
    rotation, translation = T[..., :3, :3], T[..., :3, 3]
    # Explicit sum over the last axis instead of a matmul: elementwise and therefore
    # bit-for-bit the same whatever the thread count (the generator's PNGs must be byte-identical).
    return (rotation * points[..., None, :]).sum(-1) + translation


def relative_transform(T_c2w_t: torch.Tensor, T_c2w_t1: torch.Tensor) -> torch.Tensor:
    """The transform from camera t's frame to camera t+1's frame, ``T_t1⁻¹ @ T_t``, in float64.

    Args:
        T_c2w_t, T_c2w_t1: camera-to-world matrices ``(4, 4)`` or ``(B, 4, 4)``.

    Returns:
        ``(4, 4)`` or ``(B, 4, 4)`` float64: ``X_t1 = R X_t + t``.
    """
    _check_matrix(T_c2w_t, 4, "T_c2w_t")
    _check_matrix(T_c2w_t1, 4, "T_c2w_t1")
    a, b = T_c2w_t.to(torch.float64), T_c2w_t1.to(torch.float64)
    rotation_b, translation_b = b[..., :3, :3], b[..., :3, 3:]
    # Rigid inverse (Rᵀ, -Rᵀt): exact for rotations, unlike a general matrix inverse.
    inverse_b = torch.zeros_like(b)
    inverse_b[..., :3, :3] = rotation_b.transpose(-1, -2)
    inverse_b[..., :3, 3:] = -rotation_b.transpose(-1, -2) @ translation_b
    inverse_b[..., 3, 3] = 1.0
    return inverse_b @ a


def flow_from_depth(
    depth_t: torch.Tensor,
    K: torch.Tensor,
    T_c2w_t: torch.Tensor,
    T_c2w_t1: torch.Tensor,
    eps: float = 1e-6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth optical flow from frame t to frame t+1 of a static scene.

    Each pixel of frame t is back-projected with its depth, moved into camera t+1 and projected:
    ``flow = π(K, T_t1⁻¹ T_t X_t) - (u, v)``. Exact for a static scene with exact depth;
    occlusions are not detected (a point hidden in frame t+1 still gets its geometric flow).

    Args:
        depth_t: z-depth of frame t in metres, ``(H, W)`` or ``(B, H, W)``, 0 = invalid.
        K: camera matrix ``(3, 3)`` (or ``(B, 3, 3)``), the same camera in both frames.
        T_c2w_t, T_c2w_t1: camera-to-world poses ``(4, 4)`` (or ``(B, 4, 4)``) of both frames.
        eps: minimum depth in camera t+1 for a point to count as in front of it.

    Returns:
        ``flow (2, H, W)`` (or ``(B, 2, H, W)``) in pixels, channel 0 = Δu, channel 1 = Δv, zero
        where invalid; and ``valid (H, W)`` (or ``(B, H, W)``), true where depth_t > 0, the
        point is in front of camera t+1 and it lands inside frame t+1
        (``0 ≤ u ≤ W-1``, ``0 ≤ v ≤ H-1``, with 0.001 px slack for rounding).
    """
    _check_depth(depth_t)
    batched = depth_t.dim() == 3
    depth_b = depth_t if batched else depth_t[None]
    height, width = depth_b.shape[-2:]
    relative = relative_transform(T_c2w_t, T_c2w_t1)
    if relative.dim() == 2:
        relative = relative.expand(depth_b.shape[0], 4, 4)
    K_b = K if K.dim() == 3 else K.expand(depth_b.shape[0], 3, 3)
    points_t = backproject(depth_b, K_b)
    points_t1 = transform_points(relative, points_t)
    uv_t1, z_t1 = project(points_t1, K_b, eps=eps)
    grid = pixel_grid(height, width, dtype=depth_b.dtype, device=depth_b.device)
    flow = uv_t1.permute(0, 3, 1, 2) - grid
    u1, v1 = uv_t1.unbind(-1)
    # Inside the image up to a rounding slack, so that a static camera keeps its border pixels.
    slack = 1e-3
    valid = (
        (depth_b > 0)
        & (z_t1 > eps)
        & (u1 >= -slack)
        & (u1 <= width - 1 + slack)
        & (v1 >= -slack)
        & (v1 <= height - 1 + slack)
    )
    flow = torch.where(valid[:, None], flow, torch.zeros_like(flow))
    return (flow, valid) if batched else (flow[0], valid[0])


def warp(
    image_t1: torch.Tensor,
    depth_t: torch.Tensor,
    K: torch.Tensor,
    T_c2w_t: torch.Tensor,
    T_c2w_t1: torch.Tensor,
    depth_t1: torch.Tensor | None = None,
    occlusion_tolerance: float = 0.02,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reproduce frame t by sampling frame t+1 at the positions the flow from depth gives.

    Backward warping: ``warped[:, v, u] = image_t1[:, v + Δv, u + Δu]`` with bilinear
    interpolation (``grid_sample``, ``align_corners=True``, which puts grid -1 and +1 on the
    first and last pixel centres, matching integer pixel centres).

    Args:
        image_t1: frame t+1, ``(C, H, W)`` or ``(B, C, H, W)``, any value range, floating point.
        depth_t: z-depth of frame t, ``(H, W)`` or ``(B, H, W)``, metres, 0 = invalid.
        K: camera matrix ``(3, 3)`` (or ``(B, 3, 3)``).
        T_c2w_t, T_c2w_t1: camera-to-world poses of frames t and t+1.
        depth_t1: optional z-depth of frame t+1; where given, pixels whose point lies more than
            ``occlusion_tolerance`` (relative) behind the surface that frame t+1 sees there
            are occluded and marked invalid.
        occlusion_tolerance: relative depth tolerance of the occlusion test.

    Returns:
        ``warped`` shaped like ``image_t1`` (zero where invalid) and ``valid (H, W)`` (or
        ``(B, H, W)``) as in :func:`flow_from_depth`, minus occluded pixels where
        ``depth_t1`` is given.
    """
    if image_t1.dim() not in (3, 4):
        raise ValueError(f"image_t1 must have shape (C, H, W) or (B, C, H, W), got {tuple(image_t1.shape)}")
    batched = image_t1.dim() == 4
    image_b = image_t1 if batched else image_t1[None]
    depth_b = depth_t if depth_t.dim() == 3 else depth_t[None]
    if image_b.shape[-2:] != depth_b.shape[-2:] or image_b.shape[0] != depth_b.shape[0]:
        raise ValueError(
            f"image_t1 {tuple(image_t1.shape)} and depth_t {tuple(depth_t.shape)} must have the "
            "same batch size and H, W"
        )
    height, width = depth_b.shape[-2:]
    relative = relative_transform(T_c2w_t, T_c2w_t1)
    if relative.dim() == 2:
        relative = relative.expand(depth_b.shape[0], 4, 4)
    K_b = K if K.dim() == 3 else K.expand(depth_b.shape[0], 3, 3)
    flow, valid = flow_from_depth(depth_b, K_b, T_c2w_t, T_c2w_t1)
    grid = pixel_grid(height, width, dtype=depth_b.dtype, device=depth_b.device)
    target = grid + flow  # (B, 2, H, W): where each pixel of frame t lands in frame t+1
    normalised = torch.stack(
        (2.0 * target[:, 0] / max(width - 1, 1) - 1.0, 2.0 * target[:, 1] / max(height - 1, 1) - 1.0),
        dim=-1,
    ).to(image_b.dtype)
    warped = F.grid_sample(image_b, normalised, mode="bilinear", padding_mode="zeros", align_corners=True)
    if depth_t1 is not None:
        depth_t1_b = depth_t1 if depth_t1.dim() == 3 else depth_t1[None]
        seen = F.grid_sample(
            depth_t1_b[:, None].to(image_b.dtype), normalised, mode="nearest", padding_mode="zeros",
            align_corners=True,
        )[:, 0]
        z_t1 = transform_points(relative, backproject(depth_b, K_b))[..., 2]
        valid = valid & (seen > 0) & (z_t1 <= seen * (1.0 + occlusion_tolerance))
    warped = torch.where(valid[:, None], warped, torch.zeros_like(warped))
    return (warped, valid) if batched else (warped[0], valid[0])
