"""The error model of the APR and RPR: how wrong their poses are, measured on held-out frames.

The classical fusion (:mod:`vipr.baselines.ekf`) filters with it, and the online PE
(:mod:`vipr.nets.online_pe`) starts from the filter gains it implies.

* APR (absolute) errors of neighbouring frames are strongly correlated (nearly the same image),
  which a filter that assumes white measurement noise would average away far too optimistically.
  They are modelled as an AR(1) part ``b`` (coefficient φ, a fraction ``a`` of the variance) plus
  a white part (``1 − a``): the classical shaping-filter (state augmentation) treatment of
  coloured noise.
* RPR (relative) errors are the process noise: per camera axis for Δp, isotropic for the
  rotation. A constant odometry bias integrates linearly, which the random-walk model cannot
  absorb, so a mean error that holds across the held-out pieces is removed before fusing
  (:func:`transferable_mean`); one that changes from piece to piece is not a constant of the
  RPR, and removing it would add a drift of its own on a new path.

Pure torch (float64), no Lightning; rotations through :mod:`vipr.core.geometry`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from vipr.core.errors import ConfigError, DataError
from vipr.core.geometry import so3_log

# AR(1) coefficients are capped below 1: an error that never decays is a bias, which a
# stationary model describes as φ → 1 with a vanishing innovation.
MAX_CORRELATION = 0.98


@dataclass
class NoiseModel:
    """Standard deviations of the APR's and RPR's errors, and the APR errors' correlation.

    Attributes:
        absolute_position_std: APR position error per world axis (m), ``[x, y, z]``.
        absolute_rotation_std: APR rotation error per rotation-vector component (rad).
        position_correlation, rotation_correlation: φ, the AR(1) coefficient of the correlated
            part of the APR's position / rotation errors from frame to frame (0: white).
        position_correlated_fraction, rotation_correlated_fraction: ``a``, the share of the
            error variance in the correlated part (the rest is white).
        relative_position_std: RPR Δp error per camera axis (m), ``[x, y, z]``.
        relative_rotation_std: RPR Δq error per rotation-vector component (rad).
        relative_position_bias, relative_rotation_bias: the RPR's mean Δp error (m, camera axes)
            and mean rotation error (rotation vector, rad, ``log(ΔR_trueᵀ ΔR̂)``) on the validation
            pairs, subtracted from every relative pose before fusing; the two ``*_std`` are the
            spread about these means.
        relative_position_bias_spread, relative_rotation_bias_spread: how much the RPR's mean
            error changes from one held-out piece to the next (the standard deviation of the
            pieces' means beyond their sampling error, :func:`piece_bias_spread`): on a new path
            the RPR has a mean error of about this size that no filter knows (m, rad per pair).
        source: where the figures come from (e.g. ``validation windows of runs/x/apr``).
        samples: frames (APR) they were measured on.
    """

    absolute_position_std: list[float]
    absolute_rotation_std: float
    relative_position_std: list[float]
    relative_rotation_std: float
    position_correlation: float = 0.0
    rotation_correlation: float = 0.0
    position_correlated_fraction: float = 0.0
    rotation_correlated_fraction: float = 0.0
    relative_position_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    relative_rotation_bias: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    relative_position_bias_spread: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    relative_rotation_bias_spread: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    source: str = "given"
    samples: int = 0

    def as_dict(self) -> dict:
        return asdict(self)

    def filter_terms(self) -> dict[str, torch.Tensor]:
        """The filters' per-component terms (position x, y, z, rotation x, y, z), ``(6,)`` float64
        each: ``phi`` the APR error's AR(1) coefficient, ``bias_variance`` and ``white_variance``
        its correlated and white parts, ``process_variance`` the RPR's error per step (Δp per
        camera axis, rotation) and ``rpr_bias`` what is removed from each relative pose. One
        source for the EKF (:mod:`vipr.baselines.ekf`) and the online PE (:mod:`vipr.nets.online_pe`)."""
        self.check()
        double = torch.float64
        variance = torch.tensor([*(s * s for s in self.absolute_position_std), *[self.absolute_rotation_std ** 2] * 3],
                                dtype=double)
        share = torch.tensor([self.position_correlated_fraction] * 3 + [self.rotation_correlated_fraction] * 3,
                             dtype=double)
        return {"phi": torch.tensor([self.position_correlation] * 3 + [self.rotation_correlation] * 3, dtype=double),
                "bias_variance": share * variance,
                "white_variance": (1 - share) * variance + 1e-10,
                "process_variance": torch.tensor([*(s * s for s in self.relative_position_std),
                                                  *[self.relative_rotation_std ** 2] * 3], dtype=double),
                "rpr_bias": torch.tensor([*self.relative_position_bias, *self.relative_rotation_bias], dtype=double)}

    def check(self) -> None:
        if any(len(values) != 3 for values in (self.absolute_position_std, self.relative_position_std,
                                               self.relative_position_bias, self.relative_rotation_bias,
                                               self.relative_position_bias_spread,
                                               self.relative_rotation_bias_spread)):
            raise ConfigError("noise model: per-axis standard deviations and biases need 3 values (x, y, z)")
        values = [*self.absolute_position_std, self.absolute_rotation_std, *self.relative_position_std,
                  self.relative_rotation_std]
        if not all(math.isfinite(value) and value > 0 for value in values):
            raise ConfigError(f"noise model: standard deviations must be finite and > 0, got {values}")
        spreads = [*self.relative_position_bias_spread, *self.relative_rotation_bias_spread]
        if not all(math.isfinite(value) and value >= 0 for value in spreads):
            raise ConfigError(f"noise model: bias spreads must be finite and >= 0, got {spreads}")
        for value in (self.position_correlation, self.rotation_correlation, self.position_correlated_fraction,
                      self.rotation_correlated_fraction):
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"noise model: correlations and fractions must be in [0, 1], got {value}")

    @classmethod
    def read(cls, path: str | Path) -> "NoiseModel":
        """A noise model JSON, or a fusion run's ``metrics.json`` (it holds one under ``noise``)."""
        path = Path(path)
        try:
            values = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ConfigError(f"--noise {path}: not readable JSON ({error})") from None
        values = values.get("noise", values)
        try:
            noise = cls(**values)
        except TypeError as error:
            raise ConfigError(f"--noise {path}: not a noise model ({error}); expected the keys of "
                              "vipr.core.noise.NoiseModel, e.g. a fusion run's metrics.json") from None
        noise.check()
        return noise


def ar1_plus_white(series: list[torch.Tensor]) -> tuple[float, float]:
    """(φ, a) of an AR(1)-plus-white error model from residual series ``(T_i, D)``.

    Pooled autocorrelations at lags 1 and 2: with variance share ``a`` in an AR(1) part of
    coefficient φ, ``ρ₁ = aφ`` and ``ρ₂ = aφ²``, so ``φ = ρ₂/ρ₁`` and ``a = ρ₁²/ρ₂``.
    """
    def rho(lag: int) -> float | None:
        numerator = denominator = 0.0
        for e in series:
            if len(e) > lag:
                numerator += float((e[:-lag] * e[lag:]).sum())
                denominator += 0.5 * float((e[:-lag] ** 2).sum() + (e[lag:] ** 2).sum())
        return numerator / denominator if denominator > 0 else None

    rho1, rho2 = rho(1), rho(2)
    if rho1 is None or rho1 <= 0.05:
        return 0.0, 0.0
    if rho2 is None or rho2 <= 0.0 or rho2 >= rho1:
        # ρ₂ ≤ 0: no usable lag-2 figure, so all of it AR(1) with φ = ρ₁; ρ₂ ≥ ρ₁: the errors do
        # not decay (a bias over the whole series), so φ at its cap.
        phi = min(rho1, MAX_CORRELATION) if rho2 is None or rho2 <= 0.0 else MAX_CORRELATION
        return phi, min(1.0, rho1 / phi)
    phi = min(rho2 / rho1, MAX_CORRELATION)
    return phi, min(1.0, rho1 / phi)


# Two-sided 95 % quantiles of Student's t with 1 … 10 degrees of freedom.
_T_975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228)


def t_quantile_975(degrees_of_freedom: int) -> float:
    """Student's t two-sided 95 % quantile: tabulated to 10 degrees of freedom, beyond that the
    Cornish–Fisher expansion about the normal's 1.96 (within 0.002 there)."""
    if degrees_of_freedom < 1:
        raise ValueError(f"degrees of freedom must be at least 1, got {degrees_of_freedom}")
    if degrees_of_freedom <= len(_T_975):
        return _T_975[degrees_of_freedom - 1]
    z, nu = 1.959964, float(degrees_of_freedom)
    return z + (z ** 3 + z) / (4 * nu) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * nu ** 2)


def transferable_mean(pieces: list[torch.Tensor]) -> torch.Tensor:
    """``(D,)`` the mean error over pieces ``(T_i, D)`` of consecutive pairs, per component, where
    it differs from zero at the 5 % level; 0 elsewhere.

    The test is the cluster-robust one, each held-out piece a cluster: the standard error
    ``√(k/(k−1) · Σ nᵢ² (mᵢ − m̄)²) / N`` for k pieces of nᵢ pairs with means mᵢ (m̄ the mean over
    all N pairs) against Student's t with k − 1 degrees of freedom, the usual treatment of few
    clusters. The pieces lie in different places of the training paths, and an RPR whose mean
    error changes from place to place has no constant bias for a new path, however many pairs
    each piece holds. With a single piece, pairs are the clusters.
    """
    pieces = [piece for piece in pieces if len(piece)]
    errors = torch.cat(pieces)
    mean = errors.mean(dim=0)
    clusters = pieces if len(pieces) > 1 else list(errors[:, None])
    count = len(clusters)
    if count < 2:
        return torch.zeros_like(mean)
    sizes = torch.tensor([len(cluster) for cluster in clusters], dtype=errors.dtype)[:, None]
    deviations = torch.stack([cluster.mean(dim=0) for cluster in clusters]) - mean
    standard_error = (count / (count - 1) * (sizes.square() * deviations.square()).sum(dim=0)).sqrt() / len(errors)
    return torch.where(mean.abs() > t_quantile_975(count - 1) * standard_error, mean, torch.zeros_like(mean))


def piece_bias_spread(pieces: list[torch.Tensor]) -> torch.Tensor:
    """``(D,)`` the standard deviation of the pieces' mean errors ``(T_i, D)`` beyond what their
    sampling alone gives: ``√max(0, var(mᵢ) − mean(sᵢ² / nᵢ))`` for k ≥ 2 pieces of nᵢ pairs with
    means mᵢ and spreads sᵢ (the between-piece part of a one-way random-effects model); 0 with
    fewer than two pieces of two pairs."""
    pieces = [piece for piece in pieces if len(piece) >= 2]
    if len(pieces) < 2:
        width = pieces[0].shape[-1] if pieces else 3
        return torch.zeros(width, dtype=torch.float64)
    means = torch.stack([piece.mean(dim=0) for piece in pieces])
    sampling = torch.stack([piece.var(dim=0) / len(piece) for piece in pieces]).mean(dim=0)
    return (means.var(dim=0) - sampling).clamp_min(0.0).sqrt()


#: Cameras move in a plane when their spread off it is under this share of their spread along
#: each of its axes.
LEVEL_SHARE = 0.1


def position_std_per_axis(positions: torch.Tensor, errors: torch.Tensor) -> list[float]:
    """``[x, y, z]`` the APR's position error (m) per world axis from held-out true positions
    ``(N, 3)`` and errors ``(N, 3)``.

    A camera on a vehicle keeps its height and the APR learns it, so its error off the plane the
    cameras move in can be far smaller than across it; one figure for the three axes gave the
    height the floor's error and made the filters' ellipsoids far too tall. Across the plane one
    figure for its two axes: a held-out piece covers one lane of the paths, so the split of its
    errors between those axes is the lane's direction, not the APR's on a new path. So: where the
    cameras' spread along one world axis is under :data:`LEVEL_SHARE` of their spread along each
    of the other two, that axis gets its own figure and the other two share one; elsewhere (a
    hand-held camera, or paths along one line) the three share one.
    """
    spread = positions.std(dim=0) if len(positions) > 1 else torch.zeros(3, dtype=positions.dtype)
    level = int(spread.argmin())
    across = [axis for axis in range(3) if axis != level]
    if not bool((spread[level] < LEVEL_SHARE * spread[across]).all()):
        return [_rms(errors, 1e-4)] * 3
    figures = [_rms(errors[:, across], 1e-4)] * 3
    figures[level] = _rms(errors[:, level], 1e-4)
    return figures


def _rms(values: torch.Tensor, floor: float) -> float:
    # A floor keeps a perfect stage from giving a singular filter.
    return float(max(math.sqrt(float(values.pow(2).mean())), floor))


def noise_from_residuals(absolute: list[tuple[torch.Tensor, ...]], relative: list[tuple[torch.Tensor, ...]],
                         source: str = "residuals") -> NoiseModel:
    """The noise model from predictions and truth of consecutive frames.

    Args:
        absolute: per run of consecutive frames, ``(p_hat (T, 3), R_hat (T, 3, 3), p (T, 3), R (T, 3, 3))``
            (the APR's centre-frame outputs and the truth).
        relative: per run, ``(dp_hat (T, 3), dR_hat (T, 3, 3), dp (T, 3), dR (T, 3, 3))`` of
            consecutive pairs (the RPR's and the true relative poses, camera axes).
    """
    position_series = [p_hat.double() - p.double() for p_hat, _, p, _ in absolute]
    rotation_series = [so3_log(R_hat.double() @ R.double().transpose(-1, -2)) for _, R_hat, _, R in absolute]
    frames = sum(len(series) for series in position_series)
    if frames < 3:
        raise DataError(f"noise estimation needs at least 3 validation frames, got {frames}")
    dp_pieces = [dp_hat.double() - dp.double() for dp_hat, _, dp, _ in relative]
    dr_pieces = [so3_log(dR.double().transpose(-1, -2) @ dR_hat.double()) for _, dR_hat, _, dR in relative]
    dp_errors = torch.cat(dp_pieces) if relative else torch.zeros(0, 3)
    dr_errors = torch.cat(dr_pieces) if relative else torch.zeros(0, 3)
    if len(dr_errors) < 3:
        raise DataError(f"noise estimation needs at least 3 validation pairs, got {len(dr_errors)}")
    # The RPR's mean error is removed where it holds across the pieces (its spread about what is
    # removed kept); the APR's is not: an APR bias on unseen frames differs from place to place,
    # and the AR(1) part models it.
    dp_bias, dr_bias = transferable_mean(dp_pieces), transferable_mean(dr_pieces)
    position_phi, position_share = ar1_plus_white(position_series)
    rotation_phi, rotation_share = ar1_plus_white(rotation_series)
    return NoiseModel(
        absolute_position_std=position_std_per_axis(torch.cat([p.double() for _, _, p, _ in absolute]),
                                                    torch.cat(position_series)),
        absolute_rotation_std=_rms(torch.cat(rotation_series), 1e-5),
        relative_position_std=[_rms((dp_errors - dp_bias)[:, axis], 1e-5) for axis in range(3)],
        relative_rotation_std=_rms(dr_errors - dr_bias, 1e-6),
        position_correlation=position_phi, rotation_correlation=rotation_phi,
        position_correlated_fraction=position_share, rotation_correlated_fraction=rotation_share,
        relative_position_bias=[float(v) for v in dp_bias], relative_rotation_bias=[float(v) for v in dr_bias],
        relative_position_bias_spread=[float(v) for v in piece_bias_spread(dp_pieces)],
        relative_rotation_bias_spread=[float(v) for v in piece_bias_spread(dr_pieces)],
        source=source, samples=frames,
    )
