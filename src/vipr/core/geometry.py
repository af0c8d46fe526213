"""Pose geometry in pure torch: quaternions, relative poses, errors and losses.

Conventions (docs/design.md §2), used by every function here:

* A pose is camera-to-world: ``p`` is the camera centre in world coordinates (metres) and
  ``q`` rotates camera-frame vectors into the world frame.
* Quaternions are ``(w, x, y, z)`` (kornia's order), shape ``(*, 4)``. Targets are unit norm
  with ``w >= 0`` (:func:`quaternion_hemisphere`). Files in TUM/scipy order ``(x, y, z, w)``
  are converted at the border, never here.
* The relative pose from frame n to n+1 (paper §3.2, eq. 2-3) is expressed in camera n's frame:
  ``dp = R_n^T (p_{n+1} - p_n)`` and ``dq = q_n^{-1} ⊗ q_{n+1}``; back to world,
  ``p_{n+1} = p_n + R_n dp`` and ``q_{n+1} = q_n ⊗ dq``.

No Lightning and no numpy here, so that every function runs on any device and dtype and is
differentiable where it makes sense.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import (
    axis_angle_to_rotation_matrix,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_axis_angle,
    rotation_matrix_to_quaternion,
)

__all__ = [
    "quaternion_normalize",
    "quaternion_hemisphere",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_inverse",
    "quaternion_rotate",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "so3_exp",
    "so3_log",
    "quaternion_exp",
    "quaternion_log",
    "skew",
    "quaternion_from_xyzw",
    "quaternion_to_xyzw",
    "is_rotation_matrix",
    "relative_pose",
    "compose_relative_pose",
    "pose_to_matrix",
    "matrix_to_pose",
    "position_error",
    "orientation_error_deg",
    "pose_loss",
    "median_summary",
    "recall_key",
    "RECALL_THRESHOLDS",
]


def _check_last(x: torch.Tensor, size: int, name: str) -> None:
    if x.shape[-1] != size:
        raise ValueError(f"{name} must have shape (*, {size}), got {tuple(x.shape)}")


def _check_matrix(x: torch.Tensor, name: str) -> None:
    if x.dim() < 2 or x.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (*, 3, 3), got {tuple(x.shape)}")


def quaternion_normalize(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Scale ``q`` of shape ``(*, 4)`` to unit norm; a zero quaternion stays (near) zero."""
    _check_last(q, 4, "quaternion")
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(eps)


def quaternion_hemisphere(q: torch.Tensor) -> torch.Tensor:
    """Flip ``q`` of shape ``(*, 4)`` (w, x, y, z) to the hemisphere ``w >= 0``.

    q and -q are the same rotation; targets use one of them so that a regressor sees one
    value per orientation.
    """
    _check_last(q, 4, "quaternion")
    sign = torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of quaternions ``(*, 4)`` in (w, x, y, z) order.

    As rotations, ``a ⊗ b`` applies ``b`` first, then ``a``.
    """
    _check_last(a, 4, "quaternion a")
    _check_last(b, 4, "quaternion b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quaternion_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(w, -x, -y, -z)`` of ``q`` of shape ``(*, 4)``."""
    _check_last(q, 4, "quaternion")
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quaternion_inverse(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Inverse ``q* / |q|²`` of ``q`` of shape ``(*, 4)``; the conjugate for unit quaternions."""
    norm2 = (q * q).sum(-1, keepdim=True).clamp_min(eps)
    return quaternion_conjugate(q) / norm2


def quaternion_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v`` of shape ``(*, 3)`` by unit quaternions ``q`` of shape ``(*, 4)``.

    Computes the vector part of ``q ⊗ (0, v) ⊗ q*`` in the closed form
    ``v + 2w (u × v) + 2 u × (u × v)`` with ``u = (x, y, z)``.
    """
    _check_last(q, 4, "quaternion")
    _check_last(v, 3, "vector")
    q, v = torch.broadcast_tensors(q, torch.cat((v[..., :1], v), dim=-1))
    w, u, v = q[..., :1], q[..., 1:], v[..., 1:]
    uv = torch.linalg.cross(u, v, dim=-1)
    return v + 2.0 * (w * uv + torch.linalg.cross(u, uv, dim=-1))


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(*, 3, 3)`` from quaternions ``(*, 4)`` in (w, x, y, z) order.

    ``q`` is normalised first, so any non-zero quaternion is accepted.
    """
    _check_last(q, 4, "quaternion")
    return quaternion_to_rotation_matrix(quaternion_normalize(q))


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(*, 4)`` (w, x, y, z), hemisphere ``w >= 0``, from rotations ``(*, 3, 3)``."""
    _check_matrix(matrix, "rotation matrix")
    eps = 1e-12 if matrix.dtype == torch.float64 else 1e-8
    q = rotation_matrix_to_quaternion(matrix.contiguous(), eps=eps)
    return quaternion_hemisphere(quaternion_normalize(q))


def so3_exp(rotation_vector: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(*, 3, 3)`` of rotation vectors ``(*, 3)`` (axis × angle in radians)."""
    _check_last(rotation_vector, 3, "rotation vector")
    return axis_angle_to_rotation_matrix(rotation_vector)


def so3_log(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``(*, 3)`` (angle in [0, π]) of rotation matrices ``(*, 3, 3)``."""
    _check_matrix(matrix, "rotation matrix")
    return rotation_matrix_to_axis_angle(matrix.contiguous())


def quaternion_log(q: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``(*, 3)`` (axis × angle, rad, angle in [0, π]) of unit quaternions ``(*, 4)``.

    Quaternion arithmetic only (no matrices), so that it exports to ONNX and runs on streams.
    """
    _check_last(q, 4, "quaternion")
    q = quaternion_hemisphere(q)
    sine = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(sine, q[..., :1])
    # angle / sin(angle / 2) → 2 as the angle → 0.
    return q[..., 1:] * torch.where(sine > 1e-8, angle / sine.clamp_min(1e-8), torch.full_like(sine, 2.0))


def quaternion_exp(rotation_vector: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(*, 4)`` of rotation vectors ``(*, 3)``, the inverse of :func:`quaternion_log`."""
    _check_last(rotation_vector, 3, "rotation vector")
    angle = rotation_vector.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(θ/2)/θ → 1/2 as θ → 0.
    scale = torch.where(angle > 1e-8, torch.sin(half) / angle.clamp_min(1e-8), torch.full_like(angle, 0.5))
    return torch.cat([torch.cos(half), rotation_vector * scale], dim=-1)


def skew(vector: torch.Tensor) -> torch.Tensor:
    """``[v]×`` ``(*, 3, 3)`` of vectors ``(*, 3)``: ``skew(a) @ b == a × b``."""
    _check_last(vector, 3, "vector")
    x, y, z = vector.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack([torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
                        torch.stack([-y, x, zero], -1)], -2)


def quaternion_from_xyzw(q_xyzw: torch.Tensor) -> torch.Tensor:
    """Reorder quaternions from TUM/scipy ``(x, y, z, w)`` to our ``(w, x, y, z)``."""
    _check_last(q_xyzw, 4, "quaternion")
    return q_xyzw[..., [3, 0, 1, 2]]


def quaternion_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    """Reorder quaternions from our ``(w, x, y, z)`` to TUM/scipy ``(x, y, z, w)``."""
    _check_last(q, 4, "quaternion")
    return q[..., [1, 2, 3, 0]]


def is_rotation_matrix(matrix: torch.Tensor, atol: float = 1e-3) -> torch.Tensor:
    """Whether each ``(*, 3, 3)`` matrix is a proper rotation: ``RᵀR = I`` and ``det R = +1``.

    Returns a boolean tensor of shape ``(*)``. ``atol`` bounds every entry of ``RᵀR - I`` and
    ``det R - 1``; pose files written with 6 decimals pass the default.
    """
    _check_matrix(matrix, "rotation matrix")
    eye = torch.eye(3, dtype=matrix.dtype, device=matrix.device)
    gram = matrix.transpose(-1, -2) @ matrix
    orthogonal = (gram - eye).abs().amax(dim=(-1, -2)) <= atol
    proper = (torch.linalg.det(matrix) - 1.0).abs() <= atol
    finite = torch.isfinite(matrix).all(dim=-1).all(dim=-1)
    return orthogonal & proper & finite


def relative_pose(
    p0: torch.Tensor, q0: torch.Tensor, p1: torch.Tensor, q1: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Relative pose from frame 0 to frame 1 in camera 0's frame (paper eq. 2-3).

    Args:
        p0, p1: camera centres ``(*, 3)`` in world coordinates.
        q0, q1: camera-to-world unit quaternions ``(*, 4)``, (w, x, y, z).

    Returns:
        ``dp = R_0ᵀ (p1 - p0)`` of shape ``(*, 3)`` and ``dq = q0⁻¹ ⊗ q1`` of shape ``(*, 4)``,
        the latter normalised and in the hemisphere ``w >= 0``.
    """
    _check_last(p0, 3, "position p0")
    _check_last(p1, 3, "position p1")
    q0 = quaternion_normalize(q0)
    q0_inv = quaternion_conjugate(q0)
    dp = quaternion_rotate(q0_inv, p1 - p0)
    dq = quaternion_hemisphere(quaternion_normalize(quaternion_multiply(q0_inv, q1)))
    return dp, dq


def compose_relative_pose(
    p0: torch.Tensor, q0: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`relative_pose`: ``p1 = p0 + R_0 dp`` and ``q1 = q0 ⊗ dq``.

    Shapes as in :func:`relative_pose`; ``q1`` is normalised, hemisphere ``w >= 0``.
    """
    _check_last(dp, 3, "displacement dp")
    q0 = quaternion_normalize(q0)
    p1 = p0 + quaternion_rotate(q0, dp)
    q1 = quaternion_hemisphere(quaternion_normalize(quaternion_multiply(q0, dq)))
    return p1, q1


def pose_to_matrix(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Homogeneous camera-to-world matrices ``(*, 4, 4)`` from ``p (*, 3)`` and ``q (*, 4)``."""
    _check_last(p, 3, "position")
    rotation = quaternion_to_matrix(q)
    matrix = torch.zeros(*p.shape[:-1], 4, 4, dtype=p.dtype, device=p.device)
    matrix[..., :3, :3] = rotation
    matrix[..., :3, 3] = p
    matrix[..., 3, 3] = 1.0
    return matrix


def matrix_to_pose(matrix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Split camera-to-world matrices ``(*, 4, 4)`` (or ``(*, 3, 4)``) into ``p (*, 3)``, ``q (*, 4)``."""
    if matrix.dim() < 2 or matrix.shape[-1] != 4 or matrix.shape[-2] not in (3, 4):
        raise ValueError(f"pose matrix must have shape (*, 4, 4) or (*, 3, 4), got {tuple(matrix.shape)}")
    return matrix[..., :3, 3], matrix_to_quaternion(matrix[..., :3, :3])


def position_error(p_hat: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Euclidean position error ``‖p̂ − p‖₂`` in metres, shape ``(*)`` from ``(*, 3)`` inputs."""
    _check_last(p_hat, 3, "predicted position")
    _check_last(p, 3, "position")
    return torch.linalg.vector_norm(p_hat - p, dim=-1)


def orientation_error_deg(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Angle between orientations in degrees, ``2·acos(|⟨q̂/‖q̂‖, q/‖q‖⟩|)``, shape ``(*)``.

    Sign-invariant: ``q`` and ``-q`` give the same error.
    """
    _check_last(q_hat, 4, "predicted quaternion")
    _check_last(q, 4, "quaternion")
    dot = (quaternion_normalize(q_hat) * quaternion_normalize(q)).sum(-1).abs().clamp(0.0, 1.0)
    return torch.rad2deg(2.0 * torch.acos(dot))


def pose_loss(
    p_hat: torch.Tensor,
    q_hat: torch.Tensor,
    p: torch.Tensor,
    q: torch.Tensor,
    alpha: float = 1.0,
    beta: float = 30.0,
) -> torch.Tensor:
    """The paper's pose loss ``α‖p̂ − p‖₂ + β‖q̂ − q/‖q‖‖₂`` (§3.1-3.3), averaged over ``(*)``.

    Used with (α₁, β₁) for the APR, (α₂, β₂) on relative poses for the RPR and (α₃, β₃) for
    the PE. The quaternion term takes the nearer of ``q`` and ``-q``, so the loss, like the
    metric, does not depend on the sign convention of the target; the gradient stays finite
    when the prediction equals the target (the norm's sub-gradient at 0 is 0).

    Args:
        p_hat, p: positions (or displacements) ``(*, 3)``.
        q_hat, q: quaternions ``(*, 4)`` in (w, x, y, z); ``q_hat`` is used unnormalised, as
            in the paper.
    """
    _check_last(q_hat, 4, "predicted quaternion")
    q_unit = quaternion_normalize(q)
    position_term = position_error(p_hat, p)
    rotation_term = torch.minimum(
        torch.linalg.vector_norm(q_hat - q_unit, dim=-1),
        torch.linalg.vector_norm(q_hat + q_unit, dim=-1),
    )
    return (alpha * position_term + beta * rotation_term).mean()


#: (metres, degrees) pairs at which :func:`median_summary` reports recall: (5 cm, 5°) as 7-Scenes
#: papers report it, and the three thresholds of long-term localisation benchmarks.
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def recall_key(metres: float, degrees: float) -> str:
    """The ``recall`` entry of a threshold pair, e.g. ``0.05m_5deg``."""
    return f"{metres:g}m_{degrees:g}deg"


def median_summary(
    position_errors: torch.Tensor,
    orientation_errors: torch.Tensor,
    sequences: list[str] | None = None,
    thresholds: tuple[tuple[float, float], ...] = RECALL_THRESHOLDS,
) -> dict:
    """Median errors overall and per sequence, in the ``metrics.json`` shape (docs/design.md §5).

    Args:
        position_errors: ``(N,)`` metres.
        orientation_errors: ``(N,)`` degrees.
        sequences: the sequence name of each of the N frames, or None for no breakdown.
        thresholds: (metres, degrees) pairs for ``recall``: the share of frames within both.

    Returns:
        ``{"position_median_m", "orientation_median_deg", "position_mean_m", "orientation_mean_deg",
        "frames", "recall": {"0.05m_5deg": share, …}, "sequences": {name: {...}}}`` with plain
        Python floats.
    """
    if position_errors.shape != orientation_errors.shape or position_errors.dim() != 1:
        raise ValueError(
            "position and orientation errors must both have shape (N,), got "
            f"{tuple(position_errors.shape)} and {tuple(orientation_errors.shape)}"
        )
    if position_errors.numel() == 0:
        raise ValueError("median_summary needs at least one frame, got none")

    def summary(pe: torch.Tensor, oe: torch.Tensor) -> dict:
        # torch.median returns the lower of the two middle values; the quantile is the usual
        # median (mean of both) that the paper's tables and numpy report.
        return {
            "position_median_m": float(torch.quantile(pe.double(), 0.5)),
            "orientation_median_deg": float(torch.quantile(oe.double(), 0.5)),
            "position_mean_m": float(pe.double().mean()),
            "orientation_mean_deg": float(oe.double().mean()),
            "frames": int(pe.numel()),
            "recall": {recall_key(metres, degrees): float(((pe <= metres) & (oe <= degrees)).double().mean())
                       for metres, degrees in thresholds},
        }

    result = summary(position_errors, orientation_errors)
    result["sequences"] = {}
    if sequences is not None:
        if len(sequences) != position_errors.numel():
            raise ValueError(f"got {len(sequences)} sequence names for {position_errors.numel()} errors")
        for name in sorted(set(sequences)):
            mask = torch.tensor([s == name for s in sequences], device=position_errors.device)
            result["sequences"][name] = summary(position_errors[mask], orientation_errors[mask])
    return result
