"""Rendering: pinhole rays through every pixel centre, cast against the scene, shaded.

A pixel's ray goes through its centre (integer ``(u, v)``, docs/design.md §2) with the camera-frame
direction ``((u - cx)/fx, (v - cy)/fy, 1)``: normalised to camera-z 1, so the ray parameter of
the hit *is* the z-depth that depth images store. Colour is the albedo of the hit point times
the illumination at it (materials.py), both functions of the point and its face only; hence the
render is geometrically exact: frame t equals frame t+1 warped with frame t's depth and both
poses (camera.warp), up to occlusions and resampling. Effects that break this (blur, noise,
exposure) are applied afterwards (effects.py) and never touch the depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from vipr.core.camera import pixel_grid
from vipr.core.camera import Intrinsics
from vipr.synth.materials import albedo, illumination, sky_colour
from vipr.synth.raycast import cast_rays
from vipr.synth.scene import Scene

__all__ = ["Frame", "camera_rays", "render_frames", "render_frame"]


@dataclass(frozen=True)
class Frame:
    """Rendered frames; the batch dimension B is absent for a single frame.

    Attributes:
        colour: ``(B, 3, H, W)`` float32 RGB in ``[0, 1]``.
        depth: ``(B, H, W)`` float32 z-depth in metres; 0 where the ray hits nothing (sky) or
            farther than the scene's ``max_depth_m``.
        surface: ``(B, H, W)`` int64 index of the box seen at each pixel, -1 for none.
    """

    colour: torch.Tensor
    depth: torch.Tensor
    surface: torch.Tensor


def camera_rays(intrinsics: Intrinsics, poses: torch.Tensor):
    """World-frame rays through the pixel centres of B cameras.

    Args:
        intrinsics: the pinhole camera.
        poses: ``(B, 4, 4)`` camera-to-world matrices (any float dtype; used in float32).

    Returns:
        ``origins (B·H·W, 3)`` and ``directions (B·H·W, 3)`` float32, row-major per image;
        each direction has camera-frame z = 1.
    """
    height, width = intrinsics.height, intrinsics.width
    u, v = pixel_grid(height, width, dtype=torch.float64)
    camera = torch.stack(
        ((u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, torch.ones_like(u)),
        dim=-1,
    )  # (H, W, 3)
    rotation = poses[:, :3, :3].to(torch.float64)
    # Element-wise product and sum rather than a matmul: bit-identical whatever the thread count.
    directions = (rotation[:, None, None] * camera[None, :, :, None, :]).sum(-1)  # (B, H, W, 3)
    origins = poses[:, None, None, :3, 3].to(torch.float64).expand_as(directions)
    return origins.reshape(-1, 3).to(torch.float32), directions.reshape(-1, 3).to(torch.float32)


# Box corners as (x, y, z) choices of low (0) or high (1), and the 12 edges between them.
_CORNER_BITS = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=torch.bool)
_EDGES = torch.tensor([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])
# Parts of a box nearer to the camera plane than this are left out of its screen rectangle; a
# pixel ray meets them only within a few centimetres of the camera, where trajectories never go.
_NEAR_PLANE_M = 0.02


def _group_rays(index, intrinsics: Intrinsics, poses: torch.Tensor) -> tuple[list, list[int]]:
    """Which rays of B frames can hit each group, and a near-to-far order of the groups.

    A group's bounds, clipped to the half space in front of the camera (``z ≥ 2 cm``), project
    into the rectangle spanned by the projections of the clipped box's vertices: the corners
    in front and the points where edges cross the plane (the projection of a convex set is the
    convex hull of its projected vertices). Only the pixels of that rectangle, plus one for
    rounding, are cast against the group; a group behind the camera gets none.

    Returns:
        Per group the int64 indices into the ``B·H·W`` rays (row-major per frame), and the
        group order by distance from the mean camera centre to the group's bounds.
    """
    height, width = intrinsics.height, intrinsics.width
    low, high = index.group_min.to(torch.float64), index.group_max.to(torch.float64)  # (C, 3)
    corners = torch.where(_CORNER_BITS[None], high[:, None], low[:, None])  # (C, 8, 3)
    rotation, centre = poses[:, :3, :3].to(torch.float64), poses[:, :3, 3].to(torch.float64)
    relative = corners[None] - centre[:, None, None]  # (B, C, 8, 3)
    camera = (rotation.transpose(-1, -2)[:, None, None] * relative[..., None, :]).sum(-1)
    start, end = camera[..., _EDGES[:, 0], :], camera[..., _EDGES[:, 1], :]  # (B, C, 12, 3)
    z_start, z_end = start[..., 2], end[..., 2]
    crosses = (z_start - _NEAR_PLANE_M) * (z_end - _NEAR_PLANE_M) < 0
    fraction = ((_NEAR_PLANE_M - z_start) / torch.where(crosses, z_end - z_start, torch.ones_like(z_end)))
    crossing = start + fraction[..., None] * (end - start)
    points = torch.cat((camera, crossing), dim=-2)  # (B, C, 20, 3)
    usable = torch.cat((camera[..., 2] >= _NEAR_PLANE_M, crosses), dim=-1)
    z = points[..., 2].clamp_min(_NEAR_PLANE_M)
    u = intrinsics.fx * points[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * points[..., 1] / z + intrinsics.cy
    infinity = torch.full_like(u, float("inf"))
    u0 = torch.floor(torch.where(usable, u, infinity).amin(-1)) - 1  # (B, C); +inf where behind
    u1 = torch.ceil(torch.where(usable, u, -infinity).amax(-1)) + 1
    v0 = torch.floor(torch.where(usable, v, infinity).amin(-1)) - 1
    v1 = torch.ceil(torch.where(usable, v, -infinity).amax(-1)) + 1
    columns = torch.arange(width, dtype=torch.float64)
    rows = torch.arange(height, dtype=torch.float64)
    group_rays = []
    for group in range(low.shape[0]):
        in_columns = (columns[None] >= u0[:, group, None]) & (columns[None] <= u1[:, group, None])  # (B, W)
        in_rows = (rows[None] >= v0[:, group, None]) & (rows[None] <= v1[:, group, None])  # (B, H)
        mask = in_rows[:, :, None] & in_columns[:, None, :]
        group_rays.append(mask.reshape(-1).nonzero().squeeze(1))
    mean_centre = centre.mean(0)
    gap = torch.maximum(low - mean_centre, mean_centre - high).clamp_min(0.0)
    order = torch.argsort(gap.norm(dim=-1), stable=True).tolist()
    return group_rays, order


def _cast(scene: Scene, intrinsics: Intrinsics, poses: torch.Tensor, origins, directions):
    group_rays, order = _group_rays(scene.index, intrinsics, poses)
    return cast_rays(origins, directions, scene.box_min, scene.box_max, scene.index,
                     group_rays=group_rays, order=order)


def _shade(scene: Scene, origins, directions, hits) -> torch.Tensor:
    colour = torch.zeros_like(directions)
    miss = (hits.box < 0).nonzero().squeeze(1)
    if miss.numel():
        colour[miss] = sky_colour(directions[miss])
    hit = (hits.box >= 0).nonzero().squeeze(1)
    if hit.numel():
        points = origins[hit] + hits.t[hit, None] * directions[hit]
        axis, sign, box = hits.axis[hit], hits.sign[hit], hits.box[hit]
        base, unlit = albedo(scene, points, axis, sign, box)
        light = illumination(scene, points, axis, sign)
        colour[hit] = torch.where(unlit[:, None], base, (base * light[:, None]).clamp(0.0, 1.0))
    return colour


def _render_colour(scene: Scene, intrinsics: Intrinsics, poses: torch.Tensor) -> tuple[torch.Tensor, object]:
    """Colour ``(B, H, W, 3)`` of the rays through the pixel centres of ``intrinsics``, and their hits."""
    origins, directions = camera_rays(intrinsics, poses)
    hits = _cast(scene, intrinsics, poses, origins, directions)
    colour = _shade(scene, origins, directions, hits)
    return colour.reshape(poses.shape[0], intrinsics.height, intrinsics.width, 3), hits


def render_frames(scene: Scene, intrinsics: Intrinsics, poses: torch.Tensor, *, antialias: bool = False) -> Frame:
    """Render B frames of one camera model.

    Args:
        scene: what to render.
        intrinsics: pinhole intrinsics (pixel centres at integer coordinates).
        poses: ``(B, 4, 4)`` camera-to-world matrices (OpenCV camera axes), float64 preferred.
        antialias: filter colour with a quincunx pattern: half the pixel centre's sample plus
            an eighth of each of the four pixel corners' (shared between neighbours, so about
            twice the rays of one sample per pixel). Depth and surface always come from the
            centre ray.

    Returns:
        A batched :class:`Frame`.
    """
    if poses.dim() != 3 or poses.shape[-2:] != (4, 4):
        raise ValueError(f"poses must have shape (B, 4, 4), got {tuple(poses.shape)}")
    batch, height, width = poses.shape[0], intrinsics.height, intrinsics.width
    colour, hits = _render_colour(scene, intrinsics, poses)
    if antialias:
        # Pixel corners (u ± ½, v ± ½): the pixel centres of a camera one pixel larger whose
        # principal point is half a pixel further in.
        corners = Intrinsics(fx=intrinsics.fx, fy=intrinsics.fy, cx=intrinsics.cx + 0.5, cy=intrinsics.cy + 0.5,
                             width=width + 1, height=height + 1)
        corner, _ = _render_colour(scene, corners, poses)
        colour = 0.5 * colour + 0.125 * (corner[:, :-1, :-1] + corner[:, 1:, :-1] + corner[:, :-1, 1:] + corner[:, 1:, 1:])
    in_range = (hits.box >= 0) & (hits.t <= scene.max_depth_m)
    depth = torch.where(in_range, hits.t, torch.zeros_like(hits.t))
    return Frame(
        colour=colour.permute(0, 3, 1, 2).contiguous(),
        depth=depth.reshape(batch, height, width),
        surface=hits.box.reshape(batch, height, width),
    )


def render_frame(scene: Scene, intrinsics: Intrinsics, pose: torch.Tensor, *, antialias: bool = False) -> Frame:
    """Render one frame from a camera-to-world ``pose (4, 4)``; :class:`Frame` without batch dimension."""
    if pose.shape != (4, 4):
        raise ValueError(f"pose must have shape (4, 4), got {tuple(pose.shape)}")
    frame = render_frames(scene, intrinsics, pose[None], antialias=antialias)
    return Frame(colour=frame.colour[0], depth=frame.depth[0], surface=frame.surface[0])
