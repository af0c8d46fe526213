"""Classical fusion baseline: an error-state EKF with an RTS smoother over the APR's and RPR's poses.

None of the paper's methods is a classical filter; this is the baseline a reviewer would ask
for. It fuses the two stages' test outputs as ``vipr test`` leaves them (DESIGN.md §5):

* ``<apr run>/predictions/test.csv``: absolute poses ``x, y, z, qw, qx, qy, qz`` of frames t;
* ``<rpr run>/predictions/test.csv``: relative poses ``dx … dqz`` of frame t → t+1 in camera t's
  axes (``Δp = R_tᵀ(p_{t+1} − p_t)``, ``Δq = q_t⁻¹ ⊗ q_{t+1}``).

Why an EKF + RTS smoother rather than a sliding-window pose graph: with one absolute and one
relative measurement per frame, the pose graph of a sequence is a chain, and on a chain the
Gauss-Newton solution at the linearisation point *is* the RTS-smoothed Kalman filter; the filter
is also causal-capable (``lag=0``) and a fixed lag gives the same look-ahead as ViPR.

Model (per sequence, state = pose ``(p, R)`` camera-to-world, plus an APR error state ``b``):

* motion: ``p_{n+1} = p_n + R_n Δp_n``, ``R_{n+1} = R_n ΔR_n`` with the RPR's relative pose as
  the control input; its errors (per camera axis for Δp, isotropic for the rotation) are the
  process noise;
* measurement: the APR's pose ``z_p = p + b_p + v_p``, ``z_R = exp(b_θ + v_θ) R`` (rotation errors
  as world-frame rotation vectors). APR errors of neighbouring frames are strongly correlated
  (nearly the same image), which a filter that assumes white measurement noise would average
  away far too optimistically; so the error is modelled as an AR(1) part ``b`` (coefficient φ,
  a fraction ``a`` of the error variance) plus a white part ``v`` (``1 − a``): the classical
  shaping-filter (state augmentation) treatment of coloured noise.

Errors are states in the tangent space (left perturbation ``R = exp([δθ]×) R̂``); quaternions
enter only at the border, through rotation matrices, so ``q`` and ``−q`` are the same input.

Noise estimation (:func:`estimate_noise`): honest, never from the test split. The APR and RPR
are run over the held-out **validation** windows (the tail of each training sequence, frames
neither stage trained on; ``data.validation: holdout``), exactly as the PE computes its inputs
(:mod:`vipr.data.stage_inputs`, same cache, so a pipeline that ran the PE computes nothing new),
and the residuals against the truth give the variances, φ and ``a``
(:func:`noise_from_residuals`). This is the calibration the PE's noise remedy uses too.

Pure numpy/torch; no Lightning.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from vipr.core.errors import ConfigError, DataError

METHOD = "fusion_ekf"
# Look-ahead of ViPR's PE: the pose of t uses the APR up to t+1 (and the RPR up to t+2).
DEFAULT_LAG = 1
POSE = 6  # error state of the pose: δp (3), δθ (3)
STATE = 12  # pose + APR error (b_p, b_θ)


# -- SO(3) ----------------------------------------------------------------------------------
def skew(v: np.ndarray) -> np.ndarray:
    """``[v]×`` of a 3-vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def so3_exp(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``v`` (3,) (Rodrigues)."""
    angle = float(np.linalg.norm(v))
    K = skew(v)
    if angle < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(angle) / angle * K + (1.0 - math.cos(angle)) / angle**2 * K @ K


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of the rotation matrix ``R`` (angle in [0, π])."""
    cos = min(max((np.trace(R) - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * w
    if math.pi - angle < 1e-4:
        # Near π the antisymmetric part vanishes: the axis from the symmetric part.
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        k = int(np.argmax(axis))
        axis = B[k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        if w @ axis < 0:
            axis = -axis
        return angle * axis
    return angle / (2.0 * math.sin(angle)) * w


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations of ``(N, 4)`` quaternions (w, x, y, z), any sign, any non-zero norm."""
    from vipr.core.geometry import quaternion_to_matrix

    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quaternions must have shape (N, 4), got {q.shape}")
    if not np.all(np.linalg.norm(q, axis=1) > 1e-9):
        raise ValueError("a zero quaternion has no rotation")
    return quaternion_to_matrix(torch.from_numpy(q)).numpy()


def matrices_to_quaternions(R: np.ndarray) -> np.ndarray:
    """``(N, 4)`` unit quaternions (w, x, y, z), hemisphere ``w >= 0``, of ``(N, 3, 3)`` rotations."""
    from vipr.core.geometry import matrix_to_quaternion

    return matrix_to_quaternion(torch.from_numpy(np.asarray(R, dtype=np.float64))).numpy()


# -- noise model ----------------------------------------------------------------------------
@dataclass
class NoiseModel:
    """Standard deviations of the APR's and RPR's errors, and the APR errors' correlation.

    Attributes:
        absolute_position_std: APR position error per world axis (m), ``[x, y, z]`` (estimated:
            the same for all three, see :func:`noise_from_residuals`).
        absolute_rotation_std: APR rotation error per rotation-vector component (rad).
        position_correlation, rotation_correlation: φ, the AR(1) coefficient of the correlated
            part of the APR's position / rotation errors from frame to frame (0: white).
        position_correlated_fraction, rotation_correlated_fraction: ``a``, the share of the
            error variance in the correlated part (the rest is white).
        relative_position_std: RPR Δp error per camera axis (m), ``[x, y, z]``.
        relative_rotation_std: RPR Δq error per rotation-vector component (rad).
        relative_position_bias, relative_rotation_bias: the RPR's mean Δp error (m, camera axes)
            and mean rotation error (rotation vector, rad, ``log(ΔR_trueᵀ ΔR̂)``) on the validation
            pairs, subtracted from every relative pose before fusing: a constant odometry bias
            integrates linearly, which the random-walk model cannot absorb. The two ``*_std``
            are then the spread about these means.
        source: where the figures come from (e.g. ``validation windows of runs/x/apr``).
        samples: frames (APR) and pairs (RPR) they were measured on.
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
    source: str = "given"
    samples: int = 0

    def as_dict(self) -> dict:
        return asdict(self)

    def check(self) -> None:
        values = [*self.absolute_position_std, self.absolute_rotation_std, *self.relative_position_std,
                  self.relative_rotation_std]
        if any(len(values) != 3 for values in (self.absolute_position_std, self.relative_position_std,
                                               self.relative_position_bias, self.relative_rotation_bias)):
            raise ConfigError("noise model: per-axis standard deviations and biases need 3 values (x, y, z)")
        if not all(math.isfinite(value) and value > 0 for value in values):
            raise ConfigError(f"noise model: standard deviations must be finite and > 0, got {values}")
        for value in (self.position_correlation, self.rotation_correlation, self.position_correlated_fraction,
                      self.rotation_correlated_fraction):
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"noise model: correlations and fractions must be in [0, 1], got {value}")


def _ar1_plus_white(series: list[np.ndarray]) -> tuple[float, float]:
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
        phi = min(rho1, 0.98) if rho2 is None or rho2 <= 0.0 else 0.98
        return phi, min(1.0, rho1 / phi)
    phi = min(rho2 / rho1, 0.98)
    return phi, min(1.0, rho1 / phi)


def noise_from_residuals(
    absolute: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    relative: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    source: str = "residuals",
) -> NoiseModel:
    """The noise model from predictions and truth of consecutive frames.

    Args:
        absolute: per sequence, ``(p_hat (T, 3), R_hat (T, 3, 3), p (T, 3), R (T, 3, 3))`` of
            consecutive frames (the APR's centre-frame outputs and the truth).
        relative: per sequence, ``(dp_hat (T, 3), dR_hat (T, 3, 3), dp (T, 3), dR (T, 3, 3))``
            of consecutive pairs (the RPR's and the true relative poses, camera axes).
    """
    position_series, rotation_series, frames = [], [], 0
    for p_hat, R_hat, p, R in absolute:
        position_series.append(np.asarray(p_hat, np.float64) - p)
        rotation_series.append(np.stack([so3_log(a @ b.T) for a, b in zip(R_hat, R)]) if len(R) else np.zeros((0, 3)))
        frames += len(p)
    if frames < 3:
        raise DataError(f"noise estimation needs at least 3 validation frames, got {frames}")
    positions, rotations = np.concatenate(position_series), np.concatenate(rotation_series)
    dp_errors, dr_errors = [], []
    for dp_hat, dR_hat, dp, dR in relative:
        dp_errors.append(np.asarray(dp_hat, np.float64) - dp)
        dr_errors.extend(so3_log(b.T @ a) for a, b in zip(dR_hat, dR))
    if len(dr_errors) < 3:
        raise DataError(f"noise estimation needs at least 3 validation pairs, got {len(dr_errors)}")
    dp_errors, dr_errors = np.concatenate(dp_errors), np.stack(dr_errors)
    # Root mean squares (the bias of unseen frames is part of the error, not removed); a floor
    # keeps a perfect stage from giving a singular filter.
    rms = lambda x, floor: float(max(math.sqrt(float(np.mean(x**2))), floor))  # noqa: E731
    # The RPR's mean error is removed (and its spread about the mean kept); the APR's is not: an
    # APR bias on unseen frames differs from place to place, and the AR(1) part models it.
    dp_bias, dr_bias = dp_errors.mean(axis=0), dr_errors.mean(axis=0)
    dp_errors, dr_errors = dp_errors - dp_bias, dr_errors - dr_bias
    position_phi, position_share = _ar1_plus_white(position_series)
    rotation_phi, rotation_share = _ar1_plus_white(rotation_series)
    return NoiseModel(
        # One figure for the three axes: the held-out tail of a training sequence covers a small
        # region (one lane of a zig-zag), so per-axis figures there describe its shape, not the
        # APR's errors elsewhere (industry2 --quick: 4.4 m along the lane, 0.1 m across it).
        absolute_position_std=[rms(positions, 1e-4)] * 3,
        absolute_rotation_std=rms(rotations, 1e-5),
        relative_position_std=[rms(dp_errors[:, axis], 1e-5) for axis in range(3)],
        relative_rotation_std=rms(dr_errors, 1e-6),
        position_correlation=position_phi, rotation_correlation=rotation_phi,
        position_correlated_fraction=position_share, rotation_correlated_fraction=rotation_share,
        relative_position_bias=[float(v) for v in dp_bias], relative_rotation_bias=[float(v) for v in dr_bias],
        source=source, samples=frames,
    )


# -- the filter -----------------------------------------------------------------------------
@dataclass
class _Step:
    p: np.ndarray
    R: np.ndarray
    b: np.ndarray
    P: np.ndarray


def _boxplus(step: _Step, delta: np.ndarray) -> _Step:
    return _Step(step.p + delta[:3], so3_exp(delta[3:6]) @ step.R, step.b + delta[6:], step.P)


def _boxminus(a: _Step, b: _Step) -> np.ndarray:
    return np.concatenate([a.p - b.p, so3_log(a.R @ b.R.T), a.b - b.b])


def fuse_sequence(
    p_abs: np.ndarray, R_abs: np.ndarray, dp: np.ndarray, dR: np.ndarray, noise: NoiseModel,
    lag: int | None = DEFAULT_LAG, connected: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fused poses of one sequence's frames.

    Args:
        p_abs, R_abs: the APR's poses of N frames, ``(N, 3)`` and ``(N, 3, 3)``.
        dp, dR: the RPR's relative poses frame n → n+1, ``(N-1, 3)`` and ``(N-1, 3, 3)``.
        noise: the error model (:func:`estimate_noise`).
        lag: frames of look-ahead: ``0`` the causal filter, ``k`` a fixed-lag smoother (the pose
            of n uses the measurements up to n+k; ViPR's PE has 1), ``None`` the RTS smoother
            over the whole sequence.
        connected: ``(N-1,)`` booleans, False where no relative pose links n and n+1 (a gap):
            the filter then restarts from the APR there.

    Returns:
        ``p (N, 3)`` and ``R (N, 3, 3)``.
    """
    p_abs, R_abs = np.asarray(p_abs, np.float64), np.asarray(R_abs, np.float64)
    n = len(p_abs)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    if dp.shape != (n - 1, 3) or dR.shape != (n - 1, 3, 3):
        raise ValueError(f"relative poses must have shapes ({n - 1}, 3) and ({n - 1}, 3, 3), got {dp.shape}, {dR.shape}")
    connected = np.ones(n - 1, bool) if connected is None else np.asarray(connected, bool)
    noise.check()
    # The RPR's validation bias removed: ΔR_true = ΔR̂ exp(−e), Δp_true = Δp̂ − e_p.
    dp = np.asarray(dp, np.float64) - np.asarray(noise.relative_position_bias)
    unbias = so3_exp(-np.asarray(noise.relative_rotation_bias, np.float64))
    dR = np.asarray(dR, np.float64) @ unbias
    var_p = np.asarray(noise.absolute_position_std) ** 2
    var_r = noise.absolute_rotation_std ** 2
    a_p, a_r = noise.position_correlated_fraction, noise.rotation_correlated_fraction
    phi = np.array([noise.position_correlation] * 3 + [noise.rotation_correlation] * 3)
    bias_var = np.concatenate([a_p * var_p, [a_r * var_r] * 3])
    white = np.diag(np.concatenate([(1 - a_p) * var_p, [(1 - a_r) * var_r] * 3]) + 1e-10)
    q_p = np.diag(np.asarray(noise.relative_position_std) ** 2)
    q_r = noise.relative_rotation_std ** 2 * np.eye(3)
    H = np.hstack([np.eye(POSE), np.eye(POSE)])

    def start(index: int) -> _Step:
        # A vague prior at the APR's pose; the first measurement update sets the pose.
        P = np.diag(np.concatenate([[1e4] * 3, [1.0] * 3, bias_var]))
        return _Step(p_abs[index].copy(), R_abs[index].copy(), np.zeros(POSE), P)

    def update(step: _Step, index: int) -> _Step:
        residual = np.concatenate([p_abs[index] - step.p - step.b[:3],
                                   so3_log(R_abs[index] @ step.R.T) - step.b[3:]])
        S = H @ step.P @ H.T + white
        K = np.linalg.solve(S, H @ step.P).T
        delta = K @ residual
        I_KH = np.eye(STATE) - K @ H
        updated = _boxplus(step, delta)
        updated.P = I_KH @ step.P @ I_KH.T + K @ white @ K.T
        return updated

    filtered, predicted, jacobians = [], [None], [None]
    step = update(start(0), 0)
    filtered.append(step)
    for index in range(1, n):
        if not connected[index - 1]:
            prior, F = start(index), np.zeros((STATE, STATE))
        else:
            moved = step.R @ dp[index - 1]
            R_next = step.R @ dR[index - 1]
            F = np.eye(STATE)
            F[:3, 3:6] = -skew(moved)
            F[6:, 6:] = np.diag(phi)
            Q = np.zeros((STATE, STATE))
            Q[:3, :3] = step.R @ q_p @ step.R.T
            Q[3:6, 3:6] = R_next @ q_r @ R_next.T
            Q[6:, 6:] = np.diag((1 - phi**2) * bias_var)
            prior = _Step(step.p + moved, R_next, phi * step.b, F @ step.P @ F.T + Q)
        predicted.append(prior)
        jacobians.append(F)
        step = update(prior, index)
        filtered.append(step)

    def smooth_back(smoothed: _Step, first: int, last: int) -> _Step:
        """RTS steps from ``last`` (already smoothed) back to ``first``."""
        for index in range(last - 1, first - 1, -1):
            prior, F, here = predicted[index + 1], jacobians[index + 1], filtered[index]
            if not connected[index]:
                smoothed = here
                continue
            C = np.linalg.solve(prior.P + 1e-12 * np.eye(STATE), F @ here.P).T
            corrected = _boxplus(here, C @ _boxminus(smoothed, prior))
            corrected.P = here.P + C @ (smoothed.P - prior.P) @ C.T
            smoothed = corrected
        return smoothed

    if lag is None:
        out = [filtered[-1]]
        for index in range(n - 2, -1, -1):
            out.append(smooth_back(out[-1], index, index + 1))
        out.reverse()
    else:
        if lag < 0:
            raise ConfigError(f"--lag {lag}: must be 0 (causal), a positive number of frames, or 'all'")
        out = [smooth_back(filtered[min(index + lag, n - 1)], index, min(index + lag, n - 1)) for index in range(n)]
    return np.stack([s.p for s in out]), np.stack([s.R for s in out])


# -- run folders ----------------------------------------------------------------------------
def read_rows(path: Path, columns: tuple[str, ...]) -> dict[str, dict[int, np.ndarray]]:
    """``sequence → frame → values`` of a predictions CSV with exactly ``columns`` after sequence, frame."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such file; run `vipr test` for that stage first")
    rows: dict[str, dict[int, np.ndarray]] = {}
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        expected = ["sequence", "frame", *columns]
        if reader.fieldnames != expected:
            raise DataError(f"{path}: columns {reader.fieldnames}, expected {','.join(expected)}")
        for line, row in enumerate(reader, 2):
            try:
                values = np.array([float(row[key]) for key in columns])
                frame = int(row["frame"])
            except (TypeError, ValueError):
                raise DataError(f"{path}:{line}: not a number in {row}") from None
            if not np.all(np.isfinite(values)):
                raise DataError(f"{path}:{line}: non-finite value in {row}")
            rows.setdefault(row["sequence"], {})[frame] = values
    if not rows:
        raise DataError(f"{path}: no rows")
    return rows


ABSOLUTE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
RELATIVE_COLUMNS = ("dx", "dy", "dz", "dqw", "dqx", "dqy", "dqz")


def fuse_predictions(apr: dict[str, dict[int, np.ndarray]], rpr: dict[str, dict[int, np.ndarray]],
                     noise: NoiseModel, lag: int | None = DEFAULT_LAG) -> dict[str, tuple[list[int], np.ndarray, np.ndarray]]:
    """Fuse per sequence: ``sequence → (frames, p (N, 3), q (N, 4))`` over the APR's frames."""
    result = {}
    for sequence, rows in apr.items():
        frames = sorted(rows)
        values = np.stack([rows[f] for f in frames])
        p_abs, R_abs = values[:, :3], quaternions_to_matrices(values[:, 3:])
        relative = rpr.get(sequence, {})
        connected = np.array([b == a + 1 and a in relative for a, b in zip(frames[:-1], frames[1:])], bool)
        links = np.stack([relative[a] if ok else np.array([0, 0, 0, 1.0, 0, 0, 0])
                          for a, ok in zip(frames[:-1], connected)]) if len(frames) > 1 else np.zeros((0, 7))
        dR = quaternions_to_matrices(links[:, 3:]) if len(links) else np.zeros((0, 3, 3))
        p, R = fuse_sequence(p_abs, R_abs, links[:, :3], dR, noise, lag=lag, connected=connected)
        result[sequence] = (frames, p, matrices_to_quaternions(R) if len(R) else np.zeros((0, 4)))
    return result


def method_name(lag: int | None) -> str:
    """``fusion_ekf`` at ViPR's look-ahead; other lags get their own method name in reports."""
    if lag == DEFAULT_LAG:
        return METHOD
    return f"{METHOD}_causal" if lag == 0 else f"{METHOD}_rts" if lag is None else f"{METHOD}_lag{lag}"


def _data_module(apr_run: Path, rpr_checkpoint: Path, apr_checkpoint: Path):
    """A PoseDataModule over the APR run's dataset that prepares frames as both stages were trained
    (as :meth:`vipr.stages.pe.PEModule._input_datamodule` does for the PE)."""
    from omegaconf import OmegaConf

    from vipr.data.datamodule import PoseDataModule
    from vipr.flow.settings import FlowSettings
    from vipr.stages.checkpoints import read_stage_checkpoint
    from vipr.data.stage_inputs import stage_data_settings

    config_path = apr_run / "config.yaml"
    if not config_path.is_file():
        raise ConfigError(f"--apr {apr_run}: no config.yaml (the fit's saved config names the dataset)")
    data = OmegaConf.to_container(OmegaConf.load(config_path)).get("data", {})
    data = data.get("init_args", data)
    apr = stage_data_settings(read_stage_checkpoint(apr_checkpoint, "apr", key="--apr"), apr_checkpoint, "--apr")
    rpr = stage_data_settings(read_stage_checkpoint(rpr_checkpoint, "rpr", key="--rpr"), rpr_checkpoint, "--rpr")
    if rpr["flow"] is None:
        raise ConfigError(f"--rpr {rpr_checkpoint}: trained without a data.flow section")
    if data.get("validation", "holdout") != "holdout":
        raise ConfigError(f"--apr {apr_run}: data.validation is {data.get('validation')!r}; the noise is estimated on "
                          "held-out training frames (data.validation: holdout), never on the test split")
    return PoseDataModule(
        root=str(data["root"]), format=data.get("format", "7scenes"), scenes=data.get("scenes"),
        image_frames=apr["image_frames"], short_side=apr["short_side"], crop=apr["crop"], batch_size=64,
        num_workers=0, validation="holdout", holdout_fraction=float(data.get("holdout_fraction", 0.1)),
        augment=False, crop_scale=tuple(apr["crop_scale"]), crop_shift=apr["crop_shift"],
        color_jitter=apr["color_jitter"], cache_dir=data.get("cache_dir"), flow=FlowSettings(**rpr["flow"]),
    )


def estimate_noise(apr_run: str | Path, rpr_run: str | Path, device: str = "cpu") -> NoiseModel:
    """The noise model from the APR's and RPR's errors on the held-out validation windows."""
    apr_run, rpr_run = Path(apr_run), Path(rpr_run)
    apr_checkpoint, rpr_checkpoint = apr_run / "checkpoints" / "last.ckpt", rpr_run / "checkpoints" / "last.ckpt"
    for flag, path in (("--apr", apr_checkpoint), ("--rpr", rpr_checkpoint)):
        if not path.is_file():
            raise ConfigError(f"{flag} {path.parent.parent}: no checkpoints/last.ckpt (needed to estimate the noise "
                              "on the validation frames; or pass --noise FILE)")
    # Imported only here: the data and flow modules take seconds to import.
    from vipr.core.geometry import quaternion_to_matrix, relative_pose
    from vipr.stages.checkpoints import load_stage
    from vipr.data.stage_inputs import cache_key, compute_window_predictions, load_or_compute
    data = _data_module(apr_run, rpr_checkpoint, apr_checkpoint)
    data.setup("fit")
    windows = data.windows("validation")
    if len(windows) < 3:
        raise DataError(f"{data.root}: {len(windows)} validation windows (data.holdout_fraction "
                        f"{data.holdout_fraction}); the noise estimate needs at least 3")
    keys = [(window.sequence.name, window.start) for window in windows]
    preparation = {**data.settings(), "augment": False, "view": 0}
    # The PE's cache: the same key as PEModule's clean validation view.
    path = data.cache_dir / "pe-inputs" / f"{cache_key([apr_checkpoint, rpr_checkpoint], 'validation', keys, preparation)}.npz"

    def compute():
        apr = load_stage(apr_checkpoint, "apr", key="--apr", map_location=device)
        rpr = load_stage(rpr_checkpoint, "rpr", key="--rpr", map_location=device)
        return compute_window_predictions(apr, rpr, data._loader("validation", shuffle=False), data.augmentation,
                                          torch.device(device), description="fusion noise: validation windows")

    predictions = load_or_compute(path, compute)
    truth = {key: window for key, window in zip(keys, windows)}
    by_sequence: dict[str, list[int]] = {}
    for row, (name, start) in enumerate(zip(predictions.sequences, predictions.starts.tolist())):
        by_sequence.setdefault(name, []).append(row)
    absolute, relative = [], []
    for name, rows in by_sequence.items():
        rows.sort(key=lambda row: int(predictions.starts[row]))
        # Consecutive windows only (a series must be consecutive frames for its correlation).
        starts = [int(predictions.starts[row]) for row in rows]
        runs, current = [], [rows[0]]
        for previous, row, start in zip(starts[:-1], rows[1:], starts[1:]):
            if start == previous + 1:
                current.append(row)
            else:
                runs.append(current)
                current = [row]
        runs.append(current)
        for run in runs:
            index = torch.tensor(run)
            window_truth = [truth[(name, int(predictions.starts[row]))] for row in run]
            positions = torch.stack([w.positions for w in window_truth]).double()
            quaternions = torch.stack([w.quaternions for w in window_truth]).double()
            p_hat, q_hat = predictions.p[index, 1].double(), predictions.q[index, 1].double()
            absolute.append((p_hat.numpy(), quaternion_to_matrix(q_hat).numpy(), positions[:, 1].numpy(),
                             quaternion_to_matrix(quaternions[:, 1]).numpy()))
            dp_true, dq_true = relative_pose(positions[:, 1], quaternions[:, 1], positions[:, 2], quaternions[:, 2])
            relative.append((predictions.dp[index, 1].double().numpy(),
                             quaternion_to_matrix(predictions.dq[index, 1].double()).numpy(),
                             dp_true.numpy(), quaternion_to_matrix(dq_true).numpy()))
    return noise_from_residuals(absolute, relative, source=f"validation windows (holdout) of {apr_run} and {rpr_run}")


def fuse_runs(apr_run: str | Path, rpr_run: str | Path, out: str | Path, *, lag: int | None = DEFAULT_LAG,
              noise: NoiseModel | None = None, data: str | None = None, format: str | None = None,
              device: str = "cpu") -> dict:
    """Fuse two tested runs' predictions and write ``metrics.json`` and ``predictions/test.csv`` into ``out``.

    Args:
        apr_run, rpr_run: tested run folders of the APR and RPR stages.
        out: the fusion's run folder (``<pipeline out>/fusion_ekf``); :func:`vipr.runs.report.find_runs` reads it.
        lag: look-ahead in frames (see :func:`fuse_sequence`); the default 1 is ViPR's.
        noise: the error model; default: :func:`estimate_noise` on the validation windows.
        data, format: the dataset for the ground truth (default: the APR run's config.yaml).

    Returns:
        The metrics written (``position_median_m``, ``orientation_median_deg``, ``noise``, …).
    """
    from vipr.stages.metrics import PoseEvaluation
    from vipr.runs.report import dataset_of, find_runs, ground_truth

    apr_run, rpr_run, out = Path(apr_run), Path(rpr_run), Path(out)
    apr = read_rows(apr_run / "predictions" / "test.csv", ABSOLUTE_COLUMNS)
    rpr = read_rows(rpr_run / "predictions" / "test.csv", RELATIVE_COLUMNS)
    if noise is None:
        noise = estimate_noise(apr_run, rpr_run, device=device)
    fused = fuse_predictions(apr, rpr, noise, lag=lag)
    root, data_format, scenes = dataset_of(find_runs([apr_run]), data, format)
    truth = ground_truth(root, data_format, scenes)
    evaluation = PoseEvaluation()
    for sequence, (frames, p, q) in fused.items():
        if sequence not in truth:
            raise DataError(f"{apr_run / 'predictions' / 'test.csv'}: sequence {sequence!r} is not in the test split of {root}")
        positions, quaternions, _ = truth[sequence]
        if max(frames) >= len(positions):
            raise DataError(f"{apr_run / 'predictions' / 'test.csv'}: frame {max(frames)} beyond {sequence}'s {len(positions)} frames")
        index = torch.tensor(frames)
        evaluation.update([sequence] * len(frames), index, torch.from_numpy(p), torch.from_numpy(q),
                          positions[index].double(), quaternions[index].double())
    extra = {"stage": "fusion", "method": method_name(lag), "lag": "all" if lag is None else lag,
             "apr_run": str(apr_run), "rpr_run": str(rpr_run), "noise": noise.as_dict()}
    return evaluation.write(out, "test", extra)


def parse_lag(text: str) -> int | None:
    if text == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--lag {text!r}: expected 0 (causal), a number of frames, or 'all' (RTS smoother)") from None
    if value < 0:
        raise ConfigError(f"--lag {value}: expected 0 (causal), a number of frames, or 'all' (RTS smoother)")
    return value


def read_noise(path: str | Path) -> NoiseModel:
    import json

    path = Path(path)
    try:
        values = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ConfigError(f"--noise {path}: not readable JSON ({error})") from None
    values = values.get("noise", values)  # a fusion metrics.json holds it under "noise"
    try:
        noise = NoiseModel(**values)
    except TypeError as error:
        raise ConfigError(f"--noise {path}: not a noise model ({error}); expected the keys of "
                          "vipr.baselines.fusion.NoiseModel, e.g. a fusion run's metrics.json") from None
    noise.check()
    return noise


def command(args: list[str]) -> None:
    """``vipr fuse --apr RUN --rpr RUN --out DIR [--lag 1|0|all] [--noise FILE]``."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="vipr fuse", description="Classical baseline: EKF + RTS smoother fusing a tested APR run's absolute and "
        "a tested RPR run's relative poses; writes metrics.json and predictions/test.csv for `vipr report`.")
    parser.add_argument("--apr", required=True, help="tested APR run folder (predictions/test.csv, checkpoints/last.ckpt)")
    parser.add_argument("--rpr", required=True, help="tested RPR run folder")
    parser.add_argument("--out", required=True, help="output run folder, e.g. runs/quickstart/fusion_ekf")
    parser.add_argument("--lag", default=str(DEFAULT_LAG),
                        help="look-ahead frames: 1 (default, as ViPR's PE), 0 (causal EKF), all (RTS smoother)")
    parser.add_argument("--noise", help="a noise model JSON (e.g. another fusion run's metrics.json) instead of "
                                        "estimating it on the validation windows")
    parser.add_argument("--data", help="dataset root for the ground truth (default: from the APR run's config.yaml)")
    parser.add_argument("--format", choices=["7scenes", "cambridge", "csv"], help="dataset format with --data")
    parser.add_argument("--device", default="cpu", help="device for the validation predictions (cpu, cuda)")
    options = parser.parse_args(args)
    noise = read_noise(options.noise) if options.noise else None
    metrics = fuse_runs(options.apr, options.rpr, options.out, lag=parse_lag(options.lag), noise=noise,
                        data=options.data, format=options.format, device=options.device)
    print(f"{metrics['method']}: median position {metrics['position_median_m']:.3f} m, orientation "
          f"{metrics['orientation_median_deg']:.2f}° over {metrics['frames']} frames -> {Path(options.out) / 'metrics.json'}")
