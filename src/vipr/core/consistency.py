"""Whether a method's covariances tell the truth: ellipsoid coverage and NEES of its position errors.

A fusion that hands a robot a covariance must be consistent: the true position should lie inside
the 68 % ellipsoid of its covariance about 68 % of the time, and inside the 95 % one about 95 %
of the time; the normalised estimation error squared ``NEES = eᵀ Σ⁻¹ e`` of a 3-D position error
then averages 3 (Bar-Shalom, Li and Kirubarajan, 2001, §5.4). Pure torch.
"""

from __future__ import annotations

import torch

# Quantiles of the χ² distribution with 3 degrees of freedom (scipy.stats.chi2.ppf(p, 3)).
CHI2_3 = {68: 3.505882355768179, 95: 7.814727903251179}


def nees(error: torch.Tensor, covariance: torch.Tensor) -> torch.Tensor:
    """``(N,)`` normalised errors squared of errors ``(N, 3)`` under covariances ``(N, 3, 3)``."""
    if error.dim() != 2 or error.shape[-1] != 3 or covariance.shape != (*error.shape, 3):
        raise ValueError(f"error must be (N, 3) and covariance (N, 3, 3), got {tuple(error.shape)} and "
                         f"{tuple(covariance.shape)}")
    error, covariance = error.double(), covariance.double()
    return (error[:, None, :] @ torch.linalg.solve(covariance, error[:, :, None]))[:, 0, 0]


def position_consistency(error: torch.Tensor, covariance: torch.Tensor) -> dict[str, float]:
    """``{"position_coverage_68", "position_coverage_95", "nees_mean"}`` of position errors
    ``(N, 3)`` (estimate − truth, metres) under their covariances ``(N, 3, 3)`` (m²)."""
    values = nees(error, covariance)
    return {"position_coverage_68": float((values <= CHI2_3[68]).double().mean()),
            "position_coverage_95": float((values <= CHI2_3[95]).double().mean()),
            "nees_mean": float(values.mean())}


# Upper triangles of the position (world, m²) and rotation (rotation vector, rad²) covariances,
# the columns of predictions/<split>_covariance.csv and of vipr predict's covariance CSV.
COVARIANCE_COLUMNS = tuple(f"cov_{block}_{a}{b}" for block in ("p", "r") for a, b in
                           (("x", "x"), ("x", "y"), ("x", "z"), ("y", "y"), ("y", "z"), ("z", "z")))
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def upper_triangle(covariance: torch.Tensor) -> torch.Tensor:
    """``(*, 6)`` upper-triangle entries (xx, xy, xz, yy, yz, zz) of symmetric ``(*, 3, 3)`` matrices."""
    return torch.stack([covariance[..., a, b] for a, b in _UPPER], dim=-1)


def from_upper_triangle(values: torch.Tensor) -> torch.Tensor:
    """Symmetric ``(*, 3, 3)`` matrices from :func:`upper_triangle`'s ``(*, 6)`` entries."""
    matrix = values.new_zeros(*values.shape[:-1], 3, 3)
    for index, (a, b) in enumerate(_UPPER):
        matrix[..., a, b] = values[..., index]
        matrix[..., b, a] = values[..., index]
    return matrix
