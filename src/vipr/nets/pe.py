"""The 6DoF pose estimation network (paper §3.3): stacked LSTMs fusing absolute and relative poses.

The PE reads a context of K consecutive frames centred on frame t (the paper: K = 3, the frames
t-1, t, t+1): for each context frame j the APR's absolute pose ``[p_j, q_j]`` and the RPR's
relative pose ``[Δp_j, Δq_j]`` of the pair (j, j+1). Two encodings of those inputs:

* ``absolute`` (the paper, K = 3 only): ``[p, q, Δp_world, Δq]`` per frame, ``(B, 3, 14)``, with
  Δp rotated back into the world frame with the APR orientation (paper eq. 3)
  (:func:`pose_estimation_inputs`).
* ``relative``: each context frame's *vote* for the pose of frame t, relative to the APR's pose
  at t: the APR pose of frame j carried to frame t along the RPR's relative poses, minus the APR
  pose of t (:func:`relative_pose_votes`), ``(B, K, 10)``. The inputs no longer contain where in
  the map the camera is, only how the APR's neighbouring estimates disagree with its estimate at
  t given the measured motion, so a correction learnt on the training recordings carries over
  to a path the network has not seen (docs/design.md §1).

Two stacked LSTMs (bidirectional for the relative encoding, whose centre step sees both sides of
the context) and two dense layers regress the pose of frame t, or with the relative encoding a
correction of the APR's pose at t.
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.core.geometry import (
    quaternion_conjugate,
    quaternion_log,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
)

INPUT_SIZE = 14
VOTE_SIZE = 10
INPUT_SIZES = {"absolute": INPUT_SIZE, "relative": VOTE_SIZE}


def _check(p, q, dp, dq, frames: int | None = None) -> None:
    for name, tensor, size in (("p", p, 3), ("q", q, 4), ("dp", dp, 3), ("dq", dq, 4)):
        if tensor.dim() != 3 or tensor.shape[-1] != size or tensor.shape[:2] != p.shape[:2] or (
                frames is not None and tensor.shape[1] != frames):
            expected = f"(B, {frames if frames is not None else 'K'}, {size})"
            raise ValueError(f"{name} must have shape {expected} like p, got {tuple(tensor.shape)}")


def pose_estimation_inputs(p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
    """The paper's PE input ``(B, 3, 14)`` from APR and RPR outputs (paper §3.3, Fig. 4).

    Args:
        p, q: the APR's absolute poses of frames t-1, t, t+1: ``(B, 3, 3)`` and ``(B, 3, 4)``.
        dp, dq: the RPR's relative poses of the pairs (t-1,t), (t,t+1), (t+1,t+2):
            ``(B, 3, 3)`` in each pair's first camera frame and ``(B, 3, 4)``.

    Returns:
        ``[p, q, Δp_world, Δq]`` per frame, where ``Δp_world = R(q) Δp`` is the displacement
        rotated back into the world frame with the APR's orientation (paper eq. 3), so that
        ``p_n + Δp_world,n`` estimates ``p_{n+1}``.
    """
    _check(p, q, dp, dq, frames=3)
    q_unit = quaternion_normalize(q)
    return torch.cat([p, q_unit, quaternion_rotate(q_unit, dp), quaternion_normalize(dq)], dim=-1)


def relative_pose_votes(p: torch.Tensor, q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor,
                        valid: torch.Tensor | None = None) -> torch.Tensor:
    """Each context frame's vote for the pose of the centre frame, relative to the APR's there.

    Args:
        p, q: the APR's poses of the K context frames ``(B, K, 3)``, ``(B, K, 4)``; K odd,
            frame t at index K // 2.
        dp, dq: the RPR's relative pose of the pair (j, j+1) for each context frame j
            ``(B, K, 3)`` (camera j's frame), ``(B, K, 4)``; the last frame's pair is unused.
        valid: ``(B, K)``, which context frames exist (the sequence may end inside the
            context); those must form one run around the centre. Default: all.

    Returns:
        ``(B, K, 10)`` per context frame j: the position vote offset
        ``p_j + (C_t − C_j) − p_t`` (C: the RPR path, summed world displacements
        ``R(q_j) Δp_j``, paper eq. 3), the orientation vote offset
        ``log(R_t⁻¹ R_j A_j⁻¹ A_t)`` in radians (A: the RPR's composed relative rotations), the
        path ``C_j − C_t`` and ``valid``; zeros where the frame is missing. At the centre both
        offsets are zero.
    """
    _check(p, q, dp, dq)
    batch, frames = p.shape[:2]
    if frames % 2 != 1:
        raise ValueError(f"the context must have an odd number of frames, got {frames}")
    centre = frames // 2
    mask = torch.ones(batch, frames, dtype=p.dtype, device=p.device) if valid is None else valid.to(p.dtype)
    q_unit = quaternion_normalize(q)
    dq_unit = quaternion_normalize(dq)
    # Missing frames move nowhere, so the path through the valid run is unaffected.
    step = quaternion_rotate(q_unit, dp) * mask[..., None]
    path = torch.cat([torch.zeros_like(step[:, :1]), step[:, :-1].cumsum(dim=1)], dim=1)
    path = path - path[:, centre:centre + 1]
    position_vote = p - path - p[:, centre:centre + 1]

    identity = torch.zeros_like(dq_unit[:, :1])
    identity[..., 0] = 1.0
    # A_0 = I, A_{j+1} = A_j ⊗ Δq_j: an inclusive scan of the Δq (identity where a frame is
    # missing), in log2(K) steps of whole-tensor products rather than K − 1 small ones, since
    # this runs for every streamed frame (Hillis–Steele; quaternion products are associative).
    scan = torch.where(mask[:, :-1, None] > 0, dq_unit[:, :-1], identity)
    shift = 1
    while shift < frames - 1:
        scan = torch.cat([scan[:, :shift], quaternion_normalize(quaternion_multiply(scan[:, :-shift], scan[:, shift:]))],
                         dim=1)
        shift *= 2
    composed = torch.cat([identity, scan], dim=1)
    carried = quaternion_multiply(quaternion_multiply(q_unit, quaternion_conjugate(composed)), composed[:, centre:centre + 1])
    offset = quaternion_multiply(quaternion_conjugate(q_unit[:, centre:centre + 1]).expand_as(carried), carried)
    orientation_vote = quaternion_log(quaternion_normalize(offset))
    votes = torch.cat([position_vote, orientation_vote, path], dim=-1) * mask[..., None]
    return torch.cat([votes, mask[..., None]], dim=-1)


class PoseEstimationNet(nn.Module):
    """``(B, K, input_size)`` → two outputs for frame t.

    Args:
        input_size: channels per context frame (:data:`INPUT_SIZES`).
        hidden: units of each LSTM. With the defaults (64, ``fc_hidden`` 20, the absolute
            encoding) the network has 55,207 trainable parameters, against the paper's 55,239.
        layers: stacked LSTMs (paper: 2).
        fc_hidden: units of the first dense layer.
        outputs: size of the second output: 4 (a quaternion) or 3 (a rotation vector).
        bidirectional: read the context in both directions and regress from the centre step
            (else from the last step, as the paper's causal LSTM over t-1, t, t+1).

    Returns ``p (B, 3)`` and ``q (B, outputs)``.
    """

    def __init__(self, *, input_size: int = INPUT_SIZE, hidden: int = 64, layers: int = 2, fc_hidden: int = 20,
                 outputs: int = 4, bidirectional: bool = False):
        super().__init__()
        self.input_size, self.bidirectional = input_size, bidirectional
        self.lstm = nn.LSTM(input_size, hidden, num_layers=layers, batch_first=True, bidirectional=bidirectional)
        width = hidden * (2 if bidirectional else 1)
        self.head = nn.Sequential(nn.Linear(width, fc_hidden), nn.ReLU(inplace=True), nn.Linear(fc_hidden, 3 + outputs))

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if inputs.dim() != 3 or inputs.shape[-1] != self.input_size:
            raise ValueError(f"PE inputs must have shape (B, K, {self.input_size}), got {tuple(inputs.shape)}")
        out, _ = self.lstm(inputs)
        step = out[:, inputs.shape[1] // 2] if self.bidirectional else out[:, -1]
        pose = self.head(step)
        return pose[..., :3], pose[..., 3:]
