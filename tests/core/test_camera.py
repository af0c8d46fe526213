"""Pinhole helpers: conventions, round trips, analytic flows, warping (vipr.core.camera)."""

from __future__ import annotations

import math

import pytest
import torch

from vipr.core.camera import (
    backproject,
    flow_from_depth,
    pixel_grid,
    project,
    relative_transform,
    transform_points,
    warp,
)

WIDTH, HEIGHT = 40, 30
K = torch.tensor([[50.0, 0.0, 19.5], [0.0, 48.0, 14.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def pose(rotation: torch.Tensor | None = None, centre=(0.0, 0.0, 0.0)) -> torch.Tensor:
    matrix = torch.eye(4, dtype=torch.float64)
    if rotation is not None:
        matrix[:3, :3] = rotation
    matrix[:3, 3] = torch.tensor(centre, dtype=torch.float64)
    return matrix


def rotation_about_y(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)


def test_pixel_grid_is_u_column_v_row():
    grid = pixel_grid(3, 4)
    assert grid.shape == (2, 3, 4)
    assert grid[:, 2, 1].tolist() == [1.0, 2.0]  # grid[:, v, u] == (u, v)
    assert grid[0].max() == 3 and grid[1].max() == 2


def test_opencv_axes_convention():
    uv, z = project(torch.tensor([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0]], dtype=torch.float64), K)
    assert uv[0].tolist() == [19.5, 14.5]  # on the optical axis: the principal point
    assert uv[1, 0] > 19.5  # x right -> larger u
    assert uv[2, 1] > 14.5  # y down -> larger v
    assert z.tolist() == [2.0, 2.0, 2.0]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_project_backproject_round_trip(dtype):
    generator = torch.Generator().manual_seed(0)
    depth = (0.5 + 10 * torch.rand(2, HEIGHT, WIDTH, generator=generator)).to(dtype)
    points = backproject(depth, K)
    assert points.shape == (2, HEIGHT, WIDTH, 3) and points.dtype == dtype
    uv, z = project(points, K)
    grid = pixel_grid(HEIGHT, WIDTH, dtype=dtype).permute(1, 2, 0)
    tolerance = 1e-3 if dtype == torch.float32 else 1e-9
    assert torch.allclose(uv, grid.expand_as(uv), atol=tolerance)
    assert torch.allclose(z, depth)
    # Unbatched input gives unbatched output.
    assert backproject(depth[0], K).shape == (HEIGHT, WIDTH, 3)


def test_transform_points_and_relative_transform():
    rotation = rotation_about_y(0.3)
    a, b = pose(rotation, (1.0, 2.0, 3.0)), pose(rotation_about_y(-0.2), (0.5, -1.0, 2.0))
    points = torch.randn(5, 3, dtype=torch.float64)
    world = transform_points(a, points)
    in_b = transform_points(relative_transform(a, b), points)
    assert torch.allclose(transform_points(b, in_b), world, atol=1e-12)
    assert torch.allclose(relative_transform(a, a), torch.eye(4, dtype=torch.float64), atol=1e-12)


def test_flow_of_pure_translation_on_fronto_parallel_plane():
    depth = torch.full((HEIGHT, WIDTH), 4.0, dtype=torch.float64)
    tx, ty = 0.2, -0.1
    # Camera axes equal world axes here, so the camera moves by (tx, ty, 0) in its own frame.
    flow, valid = flow_from_depth(depth, K, pose(), pose(centre=(tx, ty, 0.0)))
    assert flow.shape == (2, HEIGHT, WIDTH) and valid.shape == (HEIGHT, WIDTH)
    # The scene moves the other way: Δu = -fx·tx/Z, Δv = -fy·ty/Z for every pixel.
    expected_u, expected_v = -50.0 * tx / 4.0, -48.0 * ty / 4.0
    assert torch.allclose(flow[0][valid], torch.full_like(flow[0][valid], expected_u), atol=1e-12)
    assert torch.allclose(flow[1][valid], torch.full_like(flow[1][valid], expected_v), atol=1e-12)
    # Points that leave the image are invalid: the left columns (Δu = -2.5) and the bottom row
    # (Δv = +1.2); the rest stays inside.
    assert not valid[:, :2].any() and not valid[-1].any()
    assert valid[:-2, 3:].all()


def test_flow_of_forward_motion_expands_from_principal_point():
    depth = torch.full((HEIGHT, WIDTH), 5.0, dtype=torch.float64)
    tz = 1.0
    flow, valid = flow_from_depth(depth, K, pose(), pose(centre=(0.0, 0.0, tz)))
    u, v = pixel_grid(HEIGHT, WIDTH, dtype=torch.float64)
    # u' - cx = (u - cx)·Z/(Z - tz)
    expected_u = (u - 19.5) * (5.0 / (5.0 - tz) - 1.0)
    expected_v = (v - 14.5) * (5.0 / (5.0 - tz) - 1.0)
    assert torch.allclose(flow[0][valid], expected_u[valid], atol=1e-12)
    assert torch.allclose(flow[1][valid], expected_v[valid], atol=1e-12)


def test_flow_of_pure_rotation_is_the_homography_and_ignores_depth():
    rotation = rotation_about_y(math.radians(3.0))
    generator = torch.Generator().manual_seed(1)
    depth = 1.0 + 20.0 * torch.rand(HEIGHT, WIDTH, generator=generator, dtype=torch.float64)
    flow, valid = flow_from_depth(depth, K, pose(), pose(rotation))
    u, v = pixel_grid(HEIGHT, WIDTH, dtype=torch.float64)
    rays = torch.stack((u, v, torch.ones_like(u)), dim=-1) @ torch.linalg.inv(K).T
    rotated = rays @ rotation  # Rᵀ applied to each ray: X_t1 = Rᵀ X_t
    expected = rotated @ K.T
    expected_u = expected[..., 0] / expected[..., 2] - u
    assert valid.sum() > 0.8 * valid.numel()
    assert torch.allclose(flow[0][valid], expected_u[valid], atol=1e-9)


def test_flow_validity_mask():
    depth = torch.full((HEIGHT, WIDTH), 2.0, dtype=torch.float64)
    depth[3, 4] = 0.0
    flow, valid = flow_from_depth(depth, K, pose(), pose(centre=(0.0, 0.0, 0.0)))
    assert not valid[3, 4] and flow[:, 3, 4].tolist() == [0.0, 0.0]
    assert valid.sum() == valid.numel() - 1
    # Moving 3 m forward puts the whole 2 m plane behind the camera.
    _, valid = flow_from_depth(depth, K, pose(), pose(centre=(0.0, 0.0, 3.0)))
    assert not valid.any()


def test_flow_batched_matches_unbatched():
    depth = torch.full((2, HEIGHT, WIDTH), 3.0, dtype=torch.float64)
    depth[1] = 6.0
    a = torch.stack((pose(), pose(rotation_about_y(0.1))))
    b = torch.stack((pose(centre=(0.1, 0.0, 0.0)), pose(rotation_about_y(0.12), (0.0, 0.05, 0.1))))
    flow, valid = flow_from_depth(depth, K, a, b)
    for index in range(2):
        single, single_valid = flow_from_depth(depth[index], K, a[index], b[index])
        assert torch.equal(valid[index], single_valid)
        assert torch.allclose(flow[index], single, atol=1e-12)


def _plane_image(camera_pose: torch.Tensor, plane_z: float = 5.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Image and depth of a smooth texture on the world plane z = plane_z, seen by a camera."""
    u, v = pixel_grid(HEIGHT, WIDTH, dtype=torch.float64)
    rays = torch.stack((u, v, torch.ones_like(u)), dim=-1) @ torch.linalg.inv(K).T
    rotation, centre = camera_pose[:3, :3], camera_pose[:3, 3]
    world_rays = rays @ rotation.T
    t = (plane_z - centre[2]) / world_rays[..., 2]
    points = centre + t[..., None] * world_rays
    texture = 0.5 + 0.25 * torch.sin(2.0 * points[..., 0]) * torch.cos(1.7 * points[..., 1])
    depth = t  # rays have camera z = 1, so t is the z-depth
    return texture[None], depth


def test_warp_reproduces_frame_of_textured_plane():
    pose_t = pose()
    pose_t1 = pose(rotation_about_y(math.radians(2.0)), (0.15, 0.05, 0.2))
    image_t, depth_t = _plane_image(pose_t)
    image_t1, depth_t1 = _plane_image(pose_t1)
    warped, valid = warp(image_t1, depth_t, K, pose_t, pose_t1, depth_t1=depth_t1)
    assert warped.shape == image_t.shape and valid.sum() > 0.6 * valid.numel()
    error = (warped - image_t).abs()[0][valid]
    unwarped = (image_t1 - image_t).abs()[0][valid]
    assert error.max() < 0.01
    assert error.mean() < 0.1 * unwarped.mean()


def test_warp_with_occlusion_test_rejects_hidden_points():
    depth_t = torch.full((HEIGHT, WIDTH), 5.0, dtype=torch.float64)
    depth_t1 = depth_t.clone()
    depth_t1[:, 10:20] = 1.0  # something close in front of the plane in frame t+1
    image = torch.rand(3, HEIGHT, WIDTH, dtype=torch.float64)
    _, valid = warp(image, depth_t, K, pose(), pose(), depth_t1=depth_t1)
    assert not valid[:, 10:20].any() and valid[:, :10].all()


def test_shape_errors_name_the_shape():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        backproject(torch.zeros(5), K)
    with pytest.raises(ValueError, match="3, 3"):
        backproject(torch.ones(4, 4), torch.eye(4))
    with pytest.raises(ValueError, match=r"\(\*, 3\)"):
        project(torch.zeros(4, 2), K)
