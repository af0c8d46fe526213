"""Calibrated input noise: the project's remedy against the PE learning to copy the APR.

The remedy is the project's, not the paper's (paper §3.3 trains its PE on the APR's and RPR's
outputs and says nothing of this). The trap: the PE trains on the APR's predictions of the APR's own training images, which the
APR predicts better than images it has never seen. A PE trained on those learns to trust the
APR more than it should at test time. The remedy here makes the training inputs as wrong as
unseen inputs are: the APR's errors on the held-out validation frames (frames the APR never
trained on) are compared with its errors on training frames, and Gaussian noise makes up the
difference during PE training:

* positions: per world axis, ``σ² = max(0, s_val² − s_train²)`` with s the robust spread
  (1.4826 × median absolute deviation) of the residuals;
* orientations: a random rotation vector, per component ``σ_r² = max(0, σ_val² − σ_train²)`` with
  σ = median rotation angle / 1.5382 (the median of a Maxwell distribution);
* APR errors of neighbouring frames are strongly correlated (nearly the same image), so the
  noise of a window's three frames shares a common part: ``ε_n = √ρ·c + √(1−ρ)·e_n`` with ρ the
  lag-one correlation of the validation residuals.

All functions are pure torch (no Lightning). The PE's DataModule (:mod:`vipr.stages.pe_inputs`)
calibrates the noise at its first fit and adds it to the training batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from kornia.geometry.conversions import axis_angle_to_quaternion

from vipr.core.geometry import quaternion_conjugate, quaternion_hemisphere, quaternion_multiply, quaternion_normalize


@dataclass
class InputNoise:
    """Noise for the APR poses of a window's three frames.

    Attributes:
        position_std: ``(3,)`` metres per world axis.
        rotation_std: radians per rotation-vector component.
        correlation: ρ in [0, 1], shared between a window's frames.
    """

    position_std: torch.Tensor
    rotation_std: float
    correlation: float

    @classmethod
    def none(cls) -> "InputNoise":
        return cls(torch.zeros(3), 0.0, 0.0)

    def is_set(self) -> bool:
        return bool(self.position_std.abs().sum() > 0) or self.rotation_std > 0

    def scaled(self, factor: float) -> "InputNoise":
        return InputNoise(self.position_std * factor, self.rotation_std * factor, self.correlation)

    def to_state(self) -> dict:
        """Plain tensors and floats (a checkpoint entry that loads weights-only)."""
        return {"position_std": self.position_std.clone(), "rotation_std": float(self.rotation_std),
                "correlation": float(self.correlation)}

    @classmethod
    def from_state(cls, state: dict) -> "InputNoise":
        return cls(state["position_std"].clone(), float(state["rotation_std"]), float(state["correlation"]))

    def as_dict(self) -> dict:
        return {"position_std_m": [float(value) for value in self.position_std],
                "rotation_std_deg": float(torch.rad2deg(torch.tensor(self.rotation_std))),
                "correlation": float(self.correlation)}

    def _correlated(self, shape: tuple[int, ...], generator: torch.Generator | None) -> torch.Tensor:
        """``(B, 3, D)`` standard normal noise, correlated ρ across the 3 frames of a window."""
        common = torch.randn((shape[0], 1, shape[2]), generator=generator)
        own = torch.randn(shape, generator=generator)
        return self.correlation ** 0.5 * common + (1.0 - self.correlation) ** 0.5 * own

    def apply(self, p: torch.Tensor, q: torch.Tensor, generator: torch.Generator | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Noisy copies of APR poses ``p (B, 3, 3)``, ``q (B, 3, 4)`` (noise drawn on the CPU)."""
        noisy_p = p + (self._correlated(tuple(p.shape), generator) * self.position_std).to(p)
        if self.rotation_std <= 0:
            return noisy_p, q
        rotation = axis_angle_to_quaternion(self._correlated(tuple(p.shape), generator) * self.rotation_std).to(q)
        # A perturbation in the camera frame: q ⊗ δq.
        return noisy_p, quaternion_multiply(quaternion_normalize(q), rotation)


# Median of |v| for v ~ N(0, σ² I₃) (a Maxwell distribution) is 1.5382 σ.
MAXWELL_MEDIAN = 1.5382


def robust_std(values: torch.Tensor) -> torch.Tensor:
    """Per-column standard deviation from the median absolute deviation, ``(N, D)`` → ``(D,)``."""
    median = values.median(dim=0).values
    return 1.4826 * (values - median).abs().median(dim=0).values


def rotation_std_from_angles(angles: torch.Tensor) -> torch.Tensor:
    """σ per rotation-vector component of isotropic Gaussian rotations with these angles (robust)."""
    return angles.reshape(-1).median() / MAXWELL_MEDIAN


def _rotation_angles(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Angles (radians) of the rotations between ``q_hat`` and ``q``, ``(..., 4)`` → ``(...)``."""
    difference = quaternion_hemisphere(quaternion_multiply(quaternion_conjugate(quaternion_normalize(q)),
                                                           quaternion_normalize(q_hat)))
    return 2.0 * torch.atan2(difference[..., 1:].norm(dim=-1), difference[..., 0].clamp_min(0.0))


def calibrate(train: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
              validation: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]) -> InputNoise:
    """The noise that makes training inputs as wrong as unseen ones.

    Args:
        train, validation: ``(p_hat, q_hat, p, q)`` per split: the APR's poses of each window's
            three frames and the true ones, ``(N, 3, 3)`` and ``(N, 3, 4)``.
    """
    (tp_hat, tq_hat, tp, tq), (vp_hat, vq_hat, vp, vq) = train, validation
    train_residual = (tp_hat - tp).reshape(-1, 3).double()
    validation_residual = (vp_hat - vp).double()
    # Robust spreads: a few gross APR failures (a view mistaken for another aisle, a 180° flip)
    # would dominate variances and make the noise far larger than typical unseen errors.
    position_var = (robust_std(validation_residual.reshape(-1, 3)).pow(2) - robust_std(train_residual).pow(2))
    rotation_var = (rotation_std_from_angles(_rotation_angles(vq_hat, vq).double()) ** 2
                    - rotation_std_from_angles(_rotation_angles(tq_hat, tq).double()) ** 2)
    # Lag-one correlation: frame t-1 against t within each validation window, over all axes.
    first = validation_residual[:, 0] - validation_residual[:, 0].mean(dim=0)
    second = validation_residual[:, 1] - validation_residual[:, 1].mean(dim=0)
    denominator = first.norm() * second.norm()
    correlation = float((first * second).sum() / denominator) if denominator > 0 else 0.0
    return InputNoise(position_std=position_var.clamp_min(0.0).sqrt().float(),
                      rotation_std=float(rotation_var.clamp_min(0.0).sqrt()),
                      correlation=min(max(correlation, 0.0), 1.0))
