"""The PE's input tensor (paper §3.3): APR poses and RPR relative poses rotated back to world."""

import pytest
import torch

from vipr.core.geometry import quaternion_hemisphere, quaternion_normalize, relative_pose
from vipr.nets.pe import PoseEstimationNet, pose_estimation_inputs


def test_world_displacement_links_consecutive_positions():
    generator = torch.Generator().manual_seed(0)
    positions = torch.randn(5, 4, 3, dtype=torch.float64, generator=generator)
    quaternions = quaternion_hemisphere(quaternion_normalize(torch.randn(5, 4, 4, dtype=torch.float64,
                                                                         generator=generator)))
    dp, dq = relative_pose(positions[:, :-1], quaternions[:, :-1], positions[:, 1:], quaternions[:, 1:])
    inputs = pose_estimation_inputs(positions[:, :3], quaternions[:, :3], dp, dq)
    assert inputs.shape == (5, 3, 14)
    # With perfect APR and RPR outputs, p_n + Δp_world,n = p_{n+1} (paper eq. 3).
    torch.testing.assert_close(inputs[..., :3] + inputs[..., 7:10], positions[:, 1:])
    assert PoseEstimationNet().double()(inputs)[0].shape == (5, 3)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"dp must have shape \(B, 3, 3\)"):
        pose_estimation_inputs(torch.zeros(2, 3, 3), torch.ones(2, 3, 4), torch.zeros(2, 2, 3), torch.ones(2, 3, 4))
