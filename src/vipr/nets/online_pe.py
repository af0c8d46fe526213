"""The online PE: a recurrent network that tunes a Kalman filter of the APR and the RPR frame by frame.

Not the paper's PE (paper §3.3 reads three frames and keeps nothing from one window to the next);
the project's online fusion (docs/methods.md, "The online PE"), in the spirit of KalmanNet
(Revach et al., 2022) and of learned noise adaptation (Brossard et al., 2020, AI-IMU): the
classical filter of :mod:`vipr.baselines.ekf`, the same error-state EKF with the coupling of
heading and position errors, whose noise a recurrent network sets at every frame. It carries a
state along a whole camera stream and reads at frame n only what has arrived:

* the APR's pose of frame n, ``z_p (B, 3)``, ``z_q (B, 4)`` (the APR head of frame n's image);
* the RPR's relative pose of the pair (n-1, n), ``Δp (B, 3)`` in camera n-1's frame and
  ``Δq (B, 4)`` (docs/design.md §2).

State: the pose ``p̂ (B, 3)``, ``q̂ (B, 4)``, the APR's slowly varying error ``b (B, 6)``
(position, and rotation vector, both in world axes: the APR's error is a bias along a path, not
noise), the filter's covariance ``P (B, 12, 12)`` of the error state ``[δp, δθ, δb_p, δb_θ]``
(rotation errors as world-frame left perturbations, ``R = exp([δθ]×) R̂``, as in the EKF) and
the GRU's memory ``h (B, hidden)``. One step (:meth:`OnlineFusionNet.step`: ``predict``, which
needs no APR pose, for 1, then ``update`` for 2 to 4):

1. predict by dead reckoning with the RPR's bias removed (the part of its held-out mean error
   that holds across pieces, :func:`vipr.core.noise.transferable_mean`): ``p⁻ = p̂ + R(q̂)(Δp − e_p)``,
   ``q⁻ = q̂ ⊗ Δq ⊗ exp(−e_θ)``, ``b⁻ = φ ⊙ b``, ``P⁻ = F P Fᵀ + s_Q Q`` (F couples the heading
   error into the position: ``∂δp/∂δθ = −[R(q̂)Δp]×``);
2. the innovation of the APR against the prediction, ``ν = [z_p − p⁻ − b⁻_p, log(z_q ⊗ q⁻⁻¹) − b⁻_θ]``
   and its covariance ``S = H P⁻ Hᵀ + s_W W`` with ``H = [I I]``;
3. a GRU cell reads the whitened innovation, its size, the motion and the filter's uncertainty,
   and a dense head sets the noise scales ``s_W (6)`` of the APR's white error (per axis) and
   ``s_Q (2)`` of the RPR's error (position and rotation block), ``s = exp(out)``: it learns
   when either input deserves more or less trust than the error model gives it on average;
4. the Kalman update with those noises: ``K = P⁻ Hᵀ S⁻¹``, the state moved by ``K ν`` (the
   rotation on the left), ``P = (I − KH) P⁻ (I − KH)ᵀ + K s_W W Kᵀ`` (Joseph form).

With ``lookahead = 1`` the output of step n is the pose of frame n-1 refined with frame n (the
one-step RTS smoother, ``x̂_{n-1} + G S⁻¹ ν`` with ``G = P_{n-1} Fᵀ Hᵀ``, covariance
``P_{n-1} − G S⁻¹ Gᵀ``); with ``lookahead = 0`` it is the filtered pose of frame n. Each output
comes with a diagonal covariance (log-variances of the position, world x, y, z, m², and of the
rotation, rotation vector in the camera frame, rad²): the filter's with a learned offset,
trained with a Gaussian negative log-likelihood.

The head's last layer starts at zero, so the untrained network *is* the classical filter
(tests/stages/test_online_pe.py checks it against :func:`vipr.baselines.ekf.fuse_sequence`),
and training learns what the filter's average error model misses. The 6×6 solves are written
out as Gauss–Jordan elimination and the state is explicit tensors, so one step exports as a graph
with the state as inputs and outputs. Quaternions are (w, x, y, z).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from vipr.core.geometry import (
    quaternion_conjugate,
    quaternion_exp,
    quaternion_log,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
    quaternion_to_matrix,
    skew,
)
from vipr.core.noise import NoiseModel

#: Per-step inputs of the GRU: ν whitened (6), its squared size per block (2), Δp (3), log Δq (3),
#: the log of the innovation's predicted spread per block (2).
FEATURES = 16
#: Head outputs: log noise scales of the APR's white error (6) and of the RPR's error (2), log-variance offsets (6).
OUTPUTS = 14
MEASUREMENT, PROCESS, VARIANCES = slice(0, 6), slice(6, 8), slice(8, 14)
POSE, STATE = 6, 12
#: The prior of a stream's first frame before the APR's pose updates it, as in the EKF: position
#: vague (m²), rotation one rad².
START_VARIANCE = (1e4, 1.0)

State = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


class Prior(NamedTuple):
    """One frame's prediction (:meth:`OnlineFusionNet.predict`): the pose ``p (B, 3)``, ``q (B, 4)``
    and APR error ``error (B, 6)`` by dead reckoning; the covariance ``P⁻`` in its parts, ``fixed``
    (propagated, with the APR error's own noise) and the RPR's ``process_position`` and
    ``process_rotation`` (B, 12, 12) that the GRU scales; the innovation's spread under the average
    error model ``spread (B, 6)``; the GRU's motion features ``motion (B, 8)``; and with look-ahead 1
    the smoother's ``G = P_{n-1} Fᵀ Hᵀ (B, 12, 6)`` (else None)."""

    p: torch.Tensor
    q: torch.Tensor
    error: torch.Tensor
    fixed: torch.Tensor
    process_position: torch.Tensor
    process_rotation: torch.Tensor
    spread: torch.Tensor
    motion: torch.Tensor
    smoother: torch.Tensor | None


def solve_positive_definite(matrix: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """``X = A⁻¹ B`` for symmetric positive-definite ``A (B, n, n)`` and ``B (B, n, k)``.

    Gauss–Jordan elimination written out, one column of ``A`` at a time: ONNX has no linear
    solve, n is 6, and without pivoting the elimination is stable on a positive-definite matrix.
    """
    size = matrix.shape[-1]
    augmented = torch.cat([matrix, right], dim=-1)
    unit = torch.eye(size, dtype=matrix.dtype, device=matrix.device)
    for j in range(size):
        pivot = augmented[:, j:j + 1] / augmented[:, j:j + 1, j:j + 1]
        # Every row loses its column j (row j itself becomes zero), then row j is the pivot row.
        augmented = augmented - augmented[:, :, j:j + 1] * pivot + unit[:, j:j + 1] * pivot
    return augmented[:, :, size:]


def _measured(matrix: torch.Tensor) -> torch.Tensor:
    """``H M`` for ``H = [I I]`` (6 × 12) and ``M (B, 12, k)``: the two halves of the rows summed."""
    return matrix[:, :POSE] + matrix[:, POSE:]


class OnlineFusionNet(nn.Module):
    """A Kalman filter of APR poses and RPR steps whose noise a GRU sets (see the module docstring).

    Args:
        hidden: units of the GRU cell (its memory carried from frame to frame).
        fc_hidden: units of the head's hidden layer.
        lookahead: 0 (output the pose of the newest frame) or 1 (of the frame before it).

    Buffers set from the data (:meth:`initialise`), the error model per component (position x,
    y, z, rotation x, y, z): ``phi (6,)`` the APR error's decay per frame, ``bias_variance (6,)``
    its correlated and ``white_variance (6,)`` its white part, ``process_variance (6,)`` the
    RPR's error per step (Δp per camera axis, m², rotation, rad²) and ``rpr_bias (6,)`` its bias
    (Δp m, rotation rad; :func:`vipr.core.noise.transferable_mean`); and the scales of the motion
    features (``step_scale`` m, ``turn_scale`` rad).
    """

    def __init__(self, *, hidden: int = 64, fc_hidden: int = 32, lookahead: int = 1):
        super().__init__()
        if lookahead not in (0, 1):
            raise ValueError(f"lookahead must be 0 or 1 frame, got {lookahead}")
        self.hidden, self.lookahead = hidden, lookahead
        self.cell = nn.GRUCell(FEATURES, hidden)
        self.head = nn.Sequential(nn.Linear(hidden, fc_hidden), nn.Tanh(), nn.Linear(fc_hidden, OUTPUTS))
        # The classical filter's noise and variances until training moves them.
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        for name in ("step_scale", "turn_scale"):
            self.register_buffer(name, torch.ones(()))
        self.register_buffer("phi", torch.zeros(POSE))
        self.register_buffer("bias_variance", torch.ones(POSE))
        self.register_buffer("white_variance", torch.ones(POSE))
        self.register_buffer("process_variance", torch.full((POSE,), 1e-4))
        self.register_buffer("rpr_bias", torch.zeros(POSE))

    @torch.no_grad()
    def initialise(self, noise: NoiseModel) -> None:
        """The error model of the filter the network starts as (:meth:`NoiseModel.filter_terms`, as the EKF's)."""
        for name, value in noise.filter_terms().items():
            getattr(self, name).copy_(value)

    def start(self, z_p: torch.Tensor, z_q: torch.Tensor) -> State:
        """The state at a stream's first frame: the filter's prior (:data:`START_VARIANCE` on the
        pose, the APR error's own variance) updated with the APR's pose, in closed form; an empty memory."""
        batch = z_p.shape[0]
        prior = torch.tensor(START_VARIANCE, dtype=z_p.dtype, device=z_p.device).repeat_interleave(3)
        bias, white = self.bias_variance, self.white_variance
        total = prior + bias + white
        # One update of [V, 0; 0, B] by z = e + b + v: [V(B+W), −VB; −VB, B(V+W)] / (V+B+W), per axis.
        blocks = [[torch.diag(prior * (bias + white) / total), torch.diag(-prior * bias / total)],
                  [torch.diag(-prior * bias / total), torch.diag(bias * (prior + white) / total)]]
        covariance = torch.cat([torch.cat(row, dim=1) for row in blocks], dim=0)
        return (z_p, quaternion_normalize(z_q), z_p.new_zeros(batch, POSE), covariance.expand(batch, STATE, STATE),
                z_p.new_zeros(batch, self.hidden))

    def start_log_variance(self, batch: int) -> torch.Tensor:
        """``(batch, 6)`` log-variances of the first frame's pose (its diagonal in :meth:`start`)."""
        covariance = self.start(self.phi.new_zeros(1, 3), self.phi.new_tensor([[1.0, 0.0, 0.0, 0.0]]))[3]
        return torch.log(torch.diagonal(covariance[0, :POSE, :POSE])).expand(batch, POSE)

    def apr_error(self, state: State) -> torch.Tensor:
        """``(B, 6)`` the state's APR error with its rotation in the camera frame of the state's pose
        (the frame of the output covariance's rotation block)."""
        rotation = quaternion_rotate(quaternion_conjugate(state[1]), state[2][:, 3:])
        return torch.cat([state[2][:, :3], rotation], dim=-1)

    def _pose_variance(self, q: torch.Tensor, covariance: torch.Tensor) -> torch.Tensor:
        """``(B, 6)`` variances of a pose: the position's (world axes), the rotation's in the camera frame."""
        R = quaternion_to_matrix(q)
        rotation = R.transpose(-1, -2) @ covariance[:, 3:6, 3:6] @ R
        return torch.cat([torch.diagonal(covariance[:, :3, :3], dim1=-2, dim2=-1),
                          torch.diagonal(rotation, dim1=-2, dim2=-1)], dim=-1).clamp_min(1e-12)

    def predict(self, state: State, dp: torch.Tensor, dq: torch.Tensor) -> Prior:
        """Steps 1 and 2 of one frame without the APR's pose: dead reckoning with the RPR's step
        ``dp (B, 3)``, ``dq (B, 4)`` from ``state`` (:class:`Prior`). It needs nothing of the new
        frame's image, so a stream runs it beside the new frame's encoder (:mod:`vipr.inference.online`)."""
        p, q, error, covariance, _ = state
        batch = p.shape[0]
        dp = dp - self.rpr_bias[:3]
        dq = quaternion_normalize(quaternion_multiply(quaternion_normalize(dq), quaternion_exp(-self.rpr_bias[3:])))
        R = quaternion_to_matrix(q)
        moved = (R @ dp[:, :, None])[..., 0]
        F = torch.eye(STATE, dtype=p.dtype, device=p.device).repeat(batch, 1, 1)
        F[:, :3, 3:6] = -skew(moved)
        F[:, 6:, 6:] = torch.diag(self.phi)
        propagated = F @ covariance @ F.transpose(-1, -2)
        # Q per block (B, 12, 12): the RPR's Δp error turned into world axes, its rotation error, the APR error's.
        zero = torch.zeros(batch, STATE, STATE, dtype=p.dtype, device=p.device)
        process_position, process_rotation = zero.clone(), zero.clone()
        process_position[:, :3, :3] = R @ torch.diag(self.process_variance[:3]) @ R.transpose(-1, -2)
        process_rotation[:, 3:6, 3:6] = torch.diag(self.process_variance[3:])
        fixed = propagated + torch.block_diag(torch.zeros(POSE, POSE, dtype=p.dtype, device=p.device),
                                              torch.diag((1.0 - self.phi ** 2) * self.bias_variance))
        # The innovation's spread under the average error model, for the GRU's features.
        spread = torch.diagonal(_measured(_measured(fixed + process_position + process_rotation).transpose(-1, -2)),
                                dim1=-2, dim2=-1) + self.white_variance
        motion = torch.cat([dp / self.step_scale, quaternion_log(dq) / self.turn_scale,
                            torch.log(spread.view(batch, 2, 3).mean(-1) / self.white_variance.view(2, 3).mean(-1))],
                           dim=-1)
        smoother = None
        if self.lookahead == 1:
            carried = covariance @ F.transpose(-1, -2)
            smoother = carried[:, :, :POSE] + carried[:, :, POSE:]  # G = P_{n-1} Fᵀ Hᵀ (B, 12, 6)
        return Prior(p + moved, quaternion_normalize(quaternion_multiply(q, dq)), self.phi * error,
                     fixed, process_position, process_rotation, spread, motion, smoother)

    def update(self, state: State, prior: Prior, z_p: torch.Tensor, z_q: torch.Tensor
               ) -> tuple[State, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Steps 2 to 4 of one frame: the APR's pose ``z_p (B, 3)``, ``z_q (B, 4)`` against the
        :meth:`predict` of ``state``; returns as :meth:`step`."""
        p, q, _, covariance, h = state
        batch = p.shape[0]
        z_q = quaternion_normalize(z_q)
        # 2. The innovation, and its covariance under the average error model (the GRU's input).
        nu = torch.cat([z_p - prior.p - prior.error[:, :3],
                        quaternion_log(quaternion_normalize(quaternion_multiply(z_q, quaternion_conjugate(prior.q))))
                        - prior.error[:, 3:]], dim=-1)
        whitened = nu / prior.spread.sqrt()
        features = torch.cat([whitened, whitened.view(batch, 2, 3).square().mean(-1), prior.motion], dim=-1)
        # 3. The noise for this frame.
        h = self.cell(features, h)
        out = self.head(h)
        scale = out[:, PROCESS].exp()
        covariance_prior = (prior.fixed + prior.process_position * scale[:, :1, None]
                            + prior.process_rotation * scale[:, 1:, None])
        white = torch.diag_embed(self.white_variance * out[:, MEASUREMENT].exp())
        measured = _measured(covariance_prior)  # H P⁻ (B, 6, 12)
        innovation = _measured(measured.transpose(-1, -2)) + white  # S = H P⁻ Hᵀ + s_W W (B, 6, 6)
        # 4. Update: Kᵀ = S⁻¹ H P⁻ and S⁻¹ ν in one solve (and S⁻¹ Gᵀ for the smoother).
        columns = [measured, nu[:, :, None]]
        if self.lookahead == 1:
            columns.append(prior.smoother.transpose(-1, -2))
        solved = solve_positive_definite(innovation, torch.cat(columns, dim=-1))
        gain = solved[:, :, :STATE].transpose(-1, -2)  # K (B, 12, 6)
        correction = (gain @ nu[:, :, None])[..., 0]
        I_KH = torch.eye(STATE, dtype=p.dtype, device=p.device) - torch.cat([gain, gain], dim=-1)
        posterior = I_KH @ covariance_prior @ I_KH.transpose(-1, -2) + gain @ white @ gain.transpose(-1, -2)
        posterior = 0.5 * (posterior + posterior.transpose(-1, -2))
        p_new = prior.p + correction[:, :3]
        q_new = quaternion_normalize(quaternion_multiply(quaternion_exp(correction[:, 3:6]), prior.q))
        state = (p_new, q_new, prior.error + correction[:, 6:], posterior, h)
        if self.lookahead == 0:
            return state, p_new, q_new, torch.log(self._pose_variance(q_new, posterior)) + out[:, VARIANCES]
        # The one-step RTS smoother: x̂_{n-1} + G S⁻¹ ν, P_{n-1} − G S⁻¹ Gᵀ.
        back = (prior.smoother @ solved[:, :, STATE:STATE + 1])[..., 0]
        smoothed = covariance - prior.smoother @ solved[:, :, STATE + 1:]
        p_out = p + back[:, :3]
        q_out = quaternion_normalize(quaternion_multiply(quaternion_exp(back[:, 3:6]), q))
        return state, p_out, q_out, torch.log(self._pose_variance(q_out, smoothed)) + out[:, VARIANCES]

    def step(self, state: State, z_p: torch.Tensor, z_q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor
             ) -> tuple[State, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One frame, :meth:`predict` then :meth:`update`: the new state, and the output pose with its log-variances.

        Args:
            state: ``(p̂, q̂, b, P, h)`` after the previous frame.
            z_p, z_q: the APR's pose of this frame ``(B, 3)``, ``(B, 4)``.
            dp, dq: the RPR's relative pose previous frame → this frame ``(B, 3)``, ``(B, 4)``.

        Returns:
            ``(state, p (B, 3), q (B, 4), log_variance (B, 6))``: with lookahead 0 the pose of this
            frame, with lookahead 1 of the previous frame.
        """
        return self.update(state, self.predict(state, dp, dq), z_p, z_q)

    def forward(self, z_p: torch.Tensor, z_q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor,
                truncate: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Whole streams: ``z_p (B, T, 3)``, ``z_q (B, T, 4)``, ``dp (B, T, 3)``, ``dq (B, T, 4)``
        (``dp[:, n]`` is the step n-1 → n; ``dp[:, 0]`` is unused) → the output of every step.

        Returns ``p (B, T', 3)``, ``q (B, T', 4)``, ``log_variance (B, T', 6)`` and ``apr_error
        (B, T', 6)`` (:meth:`apr_error` of the state after the step that gave each output) for
        frames ``0 … T-1-lookahead`` (T' = T − lookahead). ``truncate`` detaches the state every
        so many steps (truncated backpropagation through time). Frame 0 has no step of its own:
        with lookahead 0 its pose is the APR's, with the filter's first covariance and no APR
        error; with lookahead 1 it comes out of step 1.
        """
        if z_p.dim() != 3 or z_p.shape[-1] != 3 or z_q.shape[:2] != z_p.shape[:2] or z_q.shape[-1] != 4:
            raise ValueError(f"z_p, z_q must have shapes (B, T, 3), (B, T, 4), got {tuple(z_p.shape)}, "
                             f"{tuple(z_q.shape)}")
        if dp.shape != z_p.shape or dq.shape != z_q.shape:
            raise ValueError(f"dp, dq must have the shapes of z_p, z_q, got {tuple(dp.shape)}, {tuple(dq.shape)}")
        state = self.start(z_p[:, 0], z_q[:, 0])
        positions, quaternions, variances, errors = [], [], [], []
        if self.lookahead == 0:
            positions, quaternions = [state[0]], [state[1]]
            variances, errors = [self.start_log_variance(z_p.shape[0])], [self.apr_error(state)]
        for index in range(1, z_p.shape[1]):
            if truncate and index % truncate == 0:
                state = tuple(part.detach() for part in state)
            state, p, q, log_variance = self.step(state, z_p[:, index], z_q[:, index], dp[:, index], dq[:, index])
            positions.append(p)
            quaternions.append(q)
            variances.append(log_variance)
            errors.append(self.apr_error(state))
        if not positions:
            empty = z_p.new_zeros(z_p.shape[0], 0, 6)
            return z_p[:, :0], z_q[:, :0], empty, empty
        return (torch.stack(positions, 1), torch.stack(quaternions, 1), torch.stack(variances, 1),
                torch.stack(errors, 1))
