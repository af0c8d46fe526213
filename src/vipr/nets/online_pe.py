"""The online PE: a recurrent learned-gain filter that fuses the APR and the RPR frame by frame.

Not the paper's PE (paper §3.3 reads three frames and keeps nothing from one window to the next);
the project's online fusion (docs/methods.md, "The online PE"), in the spirit of KalmanNet
(Revach et al., 2022): the structure of the classical filter (:mod:`vipr.baselines.ekf`), with
its gains given at every frame by a recurrent network. It carries a state along a whole camera
stream and reads at frame n only what has arrived:

* the APR's pose of frame n, ``z_p (B, 3)``, ``z_q (B, 4)`` (the APR head of frame n's image);
* the RPR's relative pose of the pair (n-1, n), ``Δp (B, 3)`` in camera n-1's frame and
  ``Δq (B, 4)`` (docs/design.md §2).

State: the pose ``p̂ (B, 3)``, ``q̂ (B, 4)``, the APR's slowly varying error ``b (B, 6)`` (position,
world; rotation vector, camera frame: the APR's error is a bias along a path, not noise), the
filter's covariance ``P (B, 6)`` (position and rotation blocks, three entries each, shared by the
three axes of a block) and the GRU's memory ``h (B, hidden)``. One step (:meth:`OnlineFusionNet.step`):

1. predict by dead reckoning with the RPR's bias removed (the part of its held-out mean error
   that holds across pieces, :func:`vipr.core.noise.transferable_mean`): ``p⁻ = p̂ + R(q̂)(Δp − e_p)``,
   ``q⁻ = q̂ ⊗ Δq ⊗ exp(−e_θ)``; the APR error decays, ``b⁻ = φ ⊙ b``;
2. the innovation of the APR against the prediction: ``ν_p = z_p − p⁻ − b⁻_p``,
   ``ν_θ = log(q⁻⁻¹ ⊗ z_q) − b⁻_θ``;
3. the gains: those of the Kalman filter of the same error model (:class:`~vipr.core.noise.NoiseModel`,
   measured on held-out frames), whose covariance ``P`` (per block: pose error, APR error, their
   cross term) is part of the state, so the gains start high and settle as the classical filter's
   do; a GRU cell reads the scaled innovation, its size, the motion and the filter's gains, and a
   dense head moves each gain's logit, ``k = σ(logit k_Kalman + Δ) ∈ (0, 1)¹²``;
4. update: ``p̂ = p⁻ + k_p ⊙ ν_p``, ``b_p = b⁻_p + k_bp ⊙ ν_p``, ``q̂ = q⁻ ⊗ exp(k_θ ⊙ ν_θ)``,
   ``b_θ = b⁻_θ + k_bθ ⊙ ν_θ``.

With ``lookahead = 1`` the output of step n is the pose of frame n-1 refined with frame n (a
one-step RTS smoother: ``p̂_{n-1} + s ⊙ k_p ⊙ ν_p``, the update carried back, s from ``P``); with
``lookahead = 0`` it is the filtered pose of frame n. Each output comes with a diagonal
covariance (log-variances of the position, world x, y, z, m², and of the rotation, rotation
vector in the camera frame, rad²): the filter's variance with a learned offset, trained with a
Gaussian negative log-likelihood.

The head's last layer starts at zero, so the untrained network is the classical filter without
the coupling of heading and position errors (:mod:`vipr.baselines.ekf` has it), and training
learns when to trust either input more or less than the filter does. The state is explicit tensors, so one step exports as a graph with the
state as inputs and outputs. Quaternions are (w, x, y, z).
"""

from __future__ import annotations

import torch
from torch import nn

from vipr.core.geometry import (
    quaternion_conjugate,
    quaternion_exp,
    quaternion_log,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
)
from vipr.core.noise import NoiseModel

#: Per-step inputs of the GRU: ν_p (3), ν_θ (3), |ν_p|, |ν_θ|, Δp (3), log Δq (3), the filter's gain logits (4).
FEATURES = 18
#: Head outputs: gain logit offsets (12: pose p, APR error p, pose θ, APR error θ), log-variance offsets (6).
OUTPUTS = 18
GAINS, VARIANCES = slice(0, 12), slice(12, 18)

State = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


def _logit(value: torch.Tensor) -> torch.Tensor:
    value = value.clamp(1e-6, 1.0 - 1e-6)
    return torch.log(value) - torch.log1p(-value)


class OnlineFusionNet(nn.Module):
    """A learned-gain filter over a stream of APR poses and RPR steps (see the module docstring).

    Args:
        hidden: units of the GRU cell (its memory carried from frame to frame).
        fc_hidden: units of the head's hidden layer.
        lookahead: 0 (output the pose of the newest frame) or 1 (of the frame before it).

    Buffers set from the data (:meth:`initialise`): the scales of the inputs
    (``innovation_scale`` m, ``rotation_scale`` rad, ``step_scale`` m, ``turn_scale`` rad), the
    error model per block (position, rotation): ``phi (2,)`` the APR error's decay per frame,
    ``bias_variance (2,)`` its correlated and ``white_variance (2,)`` its white part,
    ``process_variance (2,)`` the RPR's error per step, and ``rpr_bias (6,)`` the RPR's bias
    (Δp m, rotation rad; :func:`vipr.core.noise.transferable_mean`).
    """

    def __init__(self, *, hidden: int = 64, fc_hidden: int = 32, lookahead: int = 1):
        super().__init__()
        if lookahead not in (0, 1):
            raise ValueError(f"lookahead must be 0 or 1 frame, got {lookahead}")
        self.hidden, self.lookahead = hidden, lookahead
        self.cell = nn.GRUCell(FEATURES, hidden)
        self.head = nn.Sequential(nn.Linear(hidden, fc_hidden), nn.Tanh(), nn.Linear(fc_hidden, OUTPUTS))
        # The classical filter's gains and variances until training moves them.
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        for name in ("innovation_scale", "rotation_scale", "step_scale", "turn_scale"):
            self.register_buffer(name, torch.ones(()))
        self.register_buffer("phi", torch.zeros(2))
        self.register_buffer("bias_variance", torch.ones(2))
        self.register_buffer("white_variance", torch.ones(2))
        self.register_buffer("process_variance", torch.full((2,), 1e-4))
        self.register_buffer("rpr_bias", torch.zeros(6))

    @torch.no_grad()
    def initialise(self, noise: NoiseModel) -> None:
        """The error model of the filter the network starts as (see the module docstring).

        The position's process noise adds to the RPR's Δp error the heading error of one step
        (``step_scale``: the median step, times the rotation's per-step error): the full filter
        couples the two, this one's blocks are independent.
        """
        position_std = sum(noise.absolute_position_std) / 3
        rotation_std = noise.absolute_rotation_std
        shares = (noise.position_correlated_fraction, noise.rotation_correlated_fraction)
        self.phi.copy_(torch.tensor([noise.position_correlation, noise.rotation_correlation]))
        variances = torch.tensor([position_std ** 2, rotation_std ** 2])
        self.bias_variance.copy_(torch.tensor(shares) * variances + 1e-10)
        self.white_variance.copy_((1.0 - torch.tensor(shares)) * variances + 1e-10)
        turn = noise.relative_rotation_std ** 2
        self.process_variance.copy_(torch.tensor([sum(s * s for s in noise.relative_position_std) / 3
                                                  + float(self.step_scale) ** 2 * turn, turn]) + 1e-12)
        self.rpr_bias.copy_(torch.tensor([*noise.relative_position_bias, *noise.relative_rotation_bias]))

    def start(self, z_p: torch.Tensor, z_q: torch.Tensor) -> State:
        """The state at a stream's first frame: the classical filter after its first update from a
        vague prior (the pose is the APR's, no APR error known), an empty memory."""
        batch = z_p.shape[0]
        # P after updating a vague prior [V, 0, σ_b²] with z = e + b + v: [σ_b² + σ_v², −σ_b², σ_b²] as V → ∞.
        covariance = torch.stack([self.bias_variance + self.white_variance, -self.bias_variance,
                                  self.bias_variance], dim=-1).reshape(1, 6).expand(batch, 6)
        return (z_p, quaternion_normalize(z_q), z_p.new_zeros(batch, 6), covariance,
                z_p.new_zeros(batch, self.hidden))

    def start_log_variance(self, batch: int) -> torch.Tensor:
        """``(batch, 6)`` log-variances of the first frame's pose: the APR's alone."""
        variance = (self.bias_variance + self.white_variance).repeat_interleave(3)
        return torch.log(variance).expand(batch, 6)

    def kalman(self, covariance: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One predict-and-update of the filter's covariance ``(B, 6)`` (per block ``[P_ee, P_eb, P_bb]``).

        Returns the gains of the pose and of the APR error ``(B, 2)`` each, the posterior and the
        prior covariance ``(B, 6)``.
        """
        ee, eb, bb = covariance.view(-1, 2, 3).unbind(-1)
        phi = self.phi
        prior = torch.stack([ee + self.process_variance, phi * eb,
                             phi * phi * bb + (1.0 - phi * phi) * self.bias_variance], dim=-1)
        p_ee, p_eb, p_bb = prior.unbind(-1)
        innovation = p_ee + 2.0 * p_eb + p_bb + self.white_variance
        gain_e, gain_b = (p_ee + p_eb) / innovation, (p_eb + p_bb) / innovation
        posterior = torch.stack([p_ee - gain_e * (p_ee + p_eb), p_eb - gain_e * (p_eb + p_bb),
                                 p_bb - gain_b * (p_eb + p_bb)], dim=-1)
        return gain_e, gain_b, posterior.reshape(-1, 6), prior.reshape(-1, 6)

    def smoothing(self, previous: torch.Tensor, prior: torch.Tensor, posterior: torch.Tensor,
                  gain_e: torch.Tensor, gain_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The one-step RTS smoother per block: the factor s on the pose's update carried back, and
        the smoothed pose variance, ``(B, 2)`` each (2×2 algebra written out, so that it exports)."""
        ee, eb, _ = previous.view(-1, 2, 3).unbind(-1)
        p_ee, p_eb, p_bb = prior.view(-1, 2, 3).unbind(-1)
        u_ee, u_eb, u_bb = posterior.view(-1, 2, 3).unbind(-1)
        phi = self.phi
        determinant = (p_ee * p_bb - p_eb * p_eb).clamp_min(1e-20)
        # C = P F^T (P⁻)^{-1}, first row (the pose's), F = diag(1, φ).
        c_e = (ee * p_bb - phi * eb * p_eb) / determinant
        c_b = (-ee * p_eb + phi * eb * p_ee) / determinant
        factor = (c_e * gain_e + c_b * gain_b) / gain_e.clamp_min(1e-12)
        # P_{n-1|n} = P + C (P_{n|n} − P⁻) Cᵀ, its (e, e) entry.
        d_ee, d_eb, d_bb = u_ee - p_ee, u_eb - p_eb, u_bb - p_bb
        variance = ee + c_e * c_e * d_ee + 2.0 * c_e * c_b * d_eb + c_b * c_b * d_bb
        return factor, variance.clamp_min(1e-12)

    def step(self, state: State, z_p: torch.Tensor, z_q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor
             ) -> tuple[State, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One frame: the new state, and the output pose with its log-variances.

        Args:
            state: ``(p̂, q̂, b, P, h)`` after the previous frame.
            z_p, z_q: the APR's pose of this frame ``(B, 3)``, ``(B, 4)``.
            dp, dq: the RPR's relative pose previous frame → this frame ``(B, 3)``, ``(B, 4)``.

        Returns:
            ``(state, p (B, 3), q (B, 4), log_variance (B, 6))``: with lookahead 0 the pose of this
            frame, with lookahead 1 of the previous frame.
        """
        p, q, error, covariance, h = state
        dp = dp - self.rpr_bias[:3]
        dq = quaternion_normalize(quaternion_multiply(quaternion_normalize(dq), quaternion_exp(-self.rpr_bias[3:])))
        z_q = quaternion_normalize(z_q)
        p_prior = p + quaternion_rotate(q, dp)
        q_prior = quaternion_normalize(quaternion_multiply(q, dq))
        error_prior = self.phi.repeat_interleave(3) * error
        nu_p = z_p - p_prior - error_prior[:, :3]
        nu_theta = quaternion_log(quaternion_normalize(quaternion_multiply(quaternion_conjugate(q_prior), z_q))) \
            - error_prior[:, 3:]
        gain_e, gain_b, posterior, prior = self.kalman(covariance)
        # Per component: pose p (3), APR error p (3), pose θ (3), APR error θ (3).
        kalman = torch.stack([gain_e[:, 0], gain_b[:, 0], gain_e[:, 1], gain_b[:, 1]], dim=-1)
        scaled_p, scaled_theta = nu_p / self.innovation_scale, nu_theta / self.rotation_scale
        features = torch.cat([scaled_p, scaled_theta, scaled_p.norm(dim=-1, keepdim=True),
                              scaled_theta.norm(dim=-1, keepdim=True), dp / self.step_scale,
                              quaternion_log(dq) / self.turn_scale, _logit(kalman)], dim=-1)
        h = self.cell(features, h)
        out = self.head(h)
        gain = torch.sigmoid(_logit(kalman).repeat_interleave(3, dim=-1) + out[:, GAINS])
        update_p, update_theta = gain[:, 0:3] * nu_p, gain[:, 6:9] * nu_theta
        p_new = p_prior + update_p
        q_new = quaternion_normalize(quaternion_multiply(q_prior, quaternion_exp(update_theta)))
        error_new = error_prior + torch.cat([gain[:, 3:6] * nu_p, gain[:, 9:12] * nu_theta], dim=-1)
        state = (p_new, q_new, error_new, posterior, h)
        if self.lookahead == 0:
            variance = posterior.view(-1, 2, 3)[..., 0]
            return state, p_new, q_new, torch.log(variance).repeat_interleave(3, dim=-1) + out[:, VARIANCES]
        factor, variance = self.smoothing(covariance, prior, posterior, gain_e, gain_b)
        factor = factor.repeat_interleave(3, dim=-1)
        p_out = p + factor[:, :3] * update_p
        q_out = quaternion_normalize(quaternion_multiply(q, quaternion_exp(factor[:, 3:] * update_theta)))
        return state, p_out, q_out, torch.log(variance).repeat_interleave(3, dim=-1) + out[:, VARIANCES]

    def forward(self, z_p: torch.Tensor, z_q: torch.Tensor, dp: torch.Tensor, dq: torch.Tensor,
                truncate: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Whole streams: ``z_p (B, T, 3)``, ``z_q (B, T, 4)``, ``dp (B, T, 3)``, ``dq (B, T, 4)``
        (``dp[:, n]`` is the step n-1 → n; ``dp[:, 0]`` is unused) → the output of every step.

        Returns ``p (B, T', 3)``, ``q (B, T', 4)``, ``log_variance (B, T', 6)`` and ``apr_error
        (B, T', 6)`` (the state's APR error ``b`` after the step that gave each output) for frames
        ``0 … T-1-lookahead`` (T' = T − lookahead). ``truncate`` detaches the state every so many
        steps (truncated backpropagation through time). Frame 0 has no step of its own: with
        lookahead 0 its pose is the APR's, with the input scales as its deviations and no APR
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
            variances, errors = [self.start_log_variance(z_p.shape[0])], [state[2]]
        for index in range(1, z_p.shape[1]):
            if truncate and index % truncate == 0:
                state = tuple(part.detach() for part in state)
            state, p, q, log_variance = self.step(state, z_p[:, index], z_q[:, index], dp[:, index], dq[:, index])
            positions.append(p)
            quaternions.append(q)
            variances.append(log_variance)
            errors.append(state[2])
        if not positions:
            empty = z_p.new_zeros(z_p.shape[0], 0, 6)
            return z_p[:, :0], z_q[:, :0], empty, empty
        return (torch.stack(positions, 1), torch.stack(quaternions, 1), torch.stack(variances, 1),
                torch.stack(errors, 1))
