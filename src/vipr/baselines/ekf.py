"""An error-state EKF with a fixed-lag or RTS smoother: absolute poses fused with relative ones.

Why an EKF + RTS smoother rather than a sliding-window pose graph: with one absolute and one
relative measurement per frame, the pose graph of a sequence is a chain, and on a chain the
Gauss-Newton solution at the linearisation point *is* the RTS-smoothed Kalman filter; the filter
is also causal-capable (``lag=0``) and a fixed lag gives the same look-ahead as ViPR.

Model (per sequence; state = pose ``(p, R)`` camera-to-world, plus the APR error state ``b``):

* motion: ``p_{n+1} = p_n + R_n Δp_n``, ``R_{n+1} = R_n ΔR_n`` with the RPR's relative pose as
  the control input; its errors are the process noise;
* measurement: the APR's pose ``z_p = p + b_p + v_p``, ``z_R = exp(b_θ + v_θ) R`` (rotation
  errors as world-frame rotation vectors), ``b`` an AR(1) process and ``v`` white
  (:mod:`vipr.core.noise`).

Errors are states in the tangent space (left perturbation ``R = exp([δθ]×) R̂``); rotations are
matrices, so ``q`` and ``−q`` are the same input. Pure torch, float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from vipr.core.noise import NoiseModel
from vipr.core.errors import ConfigError
from vipr.core.geometry import skew, so3_exp, so3_log

# Look-ahead of ViPR's PE: the pose of t uses the APR up to t+1 (and the RPR up to t+2).
DEFAULT_LAG = 1
POSE = 6  # error state of the pose: δp (3), δθ (3)
STATE = 12  # pose + APR error (b_p, b_θ)
DOUBLE = torch.float64


@dataclass
class Estimate:
    """The filter's belief at one frame: pose ``p (3,)``, ``R (3, 3)``, APR error ``b (6,)``, covariance ``P (12, 12)``."""

    p: torch.Tensor
    R: torch.Tensor
    b: torch.Tensor
    P: torch.Tensor

    def plus(self, delta: torch.Tensor) -> "Estimate":
        return Estimate(self.p + delta[:3], so3_exp(delta[3:6]) @ self.R, self.b + delta[6:], self.P)

    def minus(self, other: "Estimate") -> torch.Tensor:
        return torch.cat([self.p - other.p, so3_log(self.R @ other.R.T), self.b - other.b])


class FilterModel:
    """The matrices of :mod:`vipr.baselines.ekf`'s model, from a :class:`NoiseModel`."""

    def __init__(self, noise: NoiseModel):
        terms = noise.filter_terms()
        self.phi, self.bias_var = terms["phi"], terms["bias_variance"]
        self.white = torch.diag(terms["white_variance"])
        self.q_p = torch.diag(terms["process_variance"][:3])
        self.q_r = torch.diag(terms["process_variance"][3:])
        self.H = torch.cat([torch.eye(POSE, dtype=DOUBLE), torch.eye(POSE, dtype=DOUBLE)], dim=1)
        # The RPR's bias removed (what of its held-out mean error transfers, vipr.core.noise):
        # ΔR_true = ΔR̂ exp(−e), Δp_true = Δp̂ − e_p.
        self.dp_bias = terms["rpr_bias"][:3]
        self.dR_unbias = so3_exp(-terms["rpr_bias"][3:])

    def start(self, p: torch.Tensor, R: torch.Tensor) -> Estimate:
        """A vague prior at the APR's pose; the first measurement update sets the pose."""
        P = torch.diag(torch.cat([torch.full((3,), 1e4, dtype=DOUBLE), torch.ones(3, dtype=DOUBLE), self.bias_var]))
        return Estimate(p.clone(), R.clone(), torch.zeros(POSE, dtype=DOUBLE), P)

    def update(self, prior: Estimate, p: torch.Tensor, R: torch.Tensor) -> Estimate:
        """The measurement update with the APR's pose ``(p, R)``."""
        residual = torch.cat([p - prior.p - prior.b[:3], so3_log(R @ prior.R.T) - prior.b[3:]])
        S = self.H @ prior.P @ self.H.T + self.white
        K = torch.linalg.solve(S, self.H @ prior.P).T
        I_KH = torch.eye(STATE, dtype=DOUBLE) - K @ self.H
        updated = prior.plus(K @ residual)
        updated.P = I_KH @ prior.P @ I_KH.T + K @ self.white @ K.T
        return updated

    def predict(self, estimate: Estimate, dp: torch.Tensor, dR: torch.Tensor) -> tuple[Estimate, torch.Tensor]:
        """Motion by the relative pose ``(dp, dR)``: the prior of the next frame and the Jacobian ``F``."""
        moved = estimate.R @ (dp - self.dp_bias)
        R_next = estimate.R @ dR @ self.dR_unbias
        F = torch.eye(STATE, dtype=DOUBLE)
        F[:3, 3:6] = -skew(moved)
        F[6:, 6:] = torch.diag(self.phi)
        Q = torch.zeros(STATE, STATE, dtype=DOUBLE)
        Q[:3, :3] = estimate.R @ self.q_p @ estimate.R.T
        Q[3:6, 3:6] = R_next @ self.q_r @ R_next.T
        Q[6:, 6:] = torch.diag((1 - self.phi ** 2) * self.bias_var)
        return Estimate(estimate.p + moved, R_next, self.phi * estimate.b, F @ estimate.P @ F.T + Q), F


def fuse_sequence(p_abs: torch.Tensor, R_abs: torch.Tensor, dp: torch.Tensor, dR: torch.Tensor, noise: NoiseModel,
                  lag: int | None = DEFAULT_LAG, connected: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Fused poses of one sequence's frames.

    Args:
        p_abs, R_abs: the APR's poses of N frames, ``(N, 3)`` and ``(N, 3, 3)``.
        dp, dR: the RPR's relative poses frame n → n+1, ``(N-1, 3)`` and ``(N-1, 3, 3)``.
        noise: the error model.
        lag: frames of look-ahead: ``0`` the causal filter, ``k`` a fixed-lag smoother (the pose
            of n uses the measurements up to n+k; ViPR's PE has 1), ``None`` the RTS smoother
            over the whole sequence.
        connected: ``(N-1,)`` booleans, False where no relative pose links n and n+1 (a gap):
            the filter then restarts from the APR there.

    Returns:
        ``p (N, 3)``, ``R (N, 3, 3)`` and the covariance of each pose ``(N, 2, 3, 3)``: the
        position's (world axes, m²) and the rotation's (rotation vector in the camera frame,
        rad²), float64.
    """
    p_abs, R_abs, dp, dR = (torch.as_tensor(value, dtype=DOUBLE) for value in (p_abs, R_abs, dp, dR))
    n = len(p_abs)
    if n == 0:
        return torch.zeros(0, 3, dtype=DOUBLE), torch.zeros(0, 3, 3, dtype=DOUBLE), torch.zeros(0, 2, 3, 3, dtype=DOUBLE)
    if dp.shape != (n - 1, 3) or dR.shape != (n - 1, 3, 3):
        raise ValueError(f"relative poses must have shapes ({n - 1}, 3) and ({n - 1}, 3, 3), got "
                         f"{tuple(dp.shape)}, {tuple(dR.shape)}")
    if lag is not None and lag < 0:
        raise ConfigError(f"--lag {lag}: must be 0 (causal), a positive number of frames, or 'all'")
    linked = torch.ones(n - 1, dtype=torch.bool) if connected is None else torch.as_tensor(connected, dtype=torch.bool)
    model = FilterModel(noise)
    filtered, predicted, jacobians = run_filter(model, p_abs, R_abs, dp, dR, linked)
    if lag is None:
        smoothed = [filtered[-1]]
        for index in range(n - 2, -1, -1):
            smoothed.append(smooth_back(filtered, predicted, jacobians, linked, smoothed[-1], index, index + 1))
        smoothed.reverse()
    else:
        smoothed = [smooth_back(filtered, predicted, jacobians, linked, filtered[min(index + lag, n - 1)], index,
                                min(index + lag, n - 1)) for index in range(n)]
    R = torch.stack([s.R for s in smoothed])
    P = torch.stack([s.P for s in smoothed])
    # The rotation error state is a world-frame left perturbation; the covariance is reported in
    # the camera frame (R = R̂ exp([δθ_c]×) with δθ_c = R̂ᵀ δθ), as the online PE's.
    rotation = R.transpose(-1, -2) @ P[:, 3:6, 3:6] @ R
    return torch.stack([s.p for s in smoothed]), R, torch.stack([P[:, :3, :3], rotation], dim=1)


def run_filter(model: FilterModel, p_abs, R_abs, dp, dR, linked) -> tuple[list[Estimate], list, list]:
    """The forward pass: filtered estimates, and each frame's prior and motion Jacobian (None at frame 0)."""
    filtered = [model.update(model.start(p_abs[0], R_abs[0]), p_abs[0], R_abs[0])]
    predicted: list[Estimate | None] = [None]
    jacobians: list[torch.Tensor | None] = [None]
    for index in range(1, len(p_abs)):
        if not bool(linked[index - 1]):
            prior, F = model.start(p_abs[index], R_abs[index]), torch.zeros(STATE, STATE, dtype=DOUBLE)
        else:
            prior, F = model.predict(filtered[-1], dp[index - 1], dR[index - 1])
        predicted.append(prior)
        jacobians.append(F)
        filtered.append(model.update(prior, p_abs[index], R_abs[index]))
    return filtered, predicted, jacobians


def smooth_back(filtered, predicted, jacobians, linked, smoothed: Estimate, first: int, last: int) -> Estimate:
    """RTS steps from frame ``last`` (already smoothed) back to frame ``first``."""
    for index in range(last - 1, first - 1, -1):
        prior, F, here = predicted[index + 1], jacobians[index + 1], filtered[index]
        if not bool(linked[index]):
            smoothed = here
            continue
        C = torch.linalg.solve(prior.P + 1e-12 * torch.eye(STATE, dtype=DOUBLE), F @ here.P).T
        corrected = here.plus(C @ smoothed.minus(prior))
        corrected.P = here.P + C @ (smoothed.P - prior.P) @ C.T
        smoothed = corrected
    return smoothed
