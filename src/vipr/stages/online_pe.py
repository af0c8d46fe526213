"""The online PE stage: trains :class:`~vipr.nets.online_pe.OnlineFusionNet` on whole streams.

The project's online fusion, not the paper's PE (docs/methods.md, "The online PE"). Its batches
come from :class:`~vipr.stages.pe_tracks.TrackDataModule`: in training, stretches of consecutive
frames of the training streams (APR poses of augmented views, or the truth plus a synthetic APR
error), in validation and test whole streams, one per batch, run from the first frame to the
last with the state carried along, as on a vehicle. Training backpropagates through each stretch
with the state detached every ``truncate`` frames (truncated backpropagation through time).

Loss: the paper's form ``α‖p̂ − p‖₂ + β‖q̂ − q/‖q‖‖₂`` on every output, plus ``nll_weight`` times
the Gaussian negative log-likelihood of the (detached) errors under the output's covariance,
which trains the covariance without bending the pose toward frames it calls easy.

The covariance (:func:`pose_covariance`, per block, position and rotation) is the network's
diagonal ``D`` (the filter's variance with a learned offset) plus ``w b bᵀ``: the state holds
the APR's slowly varying error ``b``, and a pose that has drifted looks to the filter just like
an APR with a bias, so whether the disagreement ``b`` is the APR's error or the pose's is not
known from the inputs. Two hypotheses, "the estimate is right" (covariance ``D``) and "the APR
is right" (the truth near the estimate plus ``b``), with weight ``w`` on the second, give the
second moment ``D + w b bᵀ`` about the estimate. ``w`` (one per block, starting at ½) is learned
with the network by the same likelihood (its own learning rate: it is one scalar); a checkpoint
from before it has none (``w = 0``).

The covariance is then calibrated on the held-out validation streams at each validation: one
factor per block, so that 95 % of the validation frames fall inside the 95 % ellipsoid. Test
and streaming use the calibrated covariance (buffers in the checkpoint, so the last checkpoint
holds the factors of its own weights when every epoch is validated, as the shipped configs do).
"""

from __future__ import annotations

import torch
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable

from vipr.core.consistency import CHI2_3, nees
from vipr.core.errors import ConfigError
from vipr.core.geometry import (
    pose_loss,
    quaternion_conjugate,
    quaternion_log,
    quaternion_multiply,
    quaternion_normalize,
)
from vipr.core.noise import NoiseModel
from vipr.nets.online_pe import OnlineFusionNet
from vipr.stages.base import NOT_HYPERPARAMETERS, AbsolutePoseStage
from vipr.stages.metrics import CovarianceEvaluation

STAGE = "pe_online"


def rotation_errors(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` rotation vectors from the estimate to the truth, in the estimate's camera frame."""
    return quaternion_log(quaternion_normalize(quaternion_multiply(quaternion_conjugate(quaternion_normalize(q_hat)),
                                                                   quaternion_normalize(q))))


def diagonal_covariance(log_variance: torch.Tensor) -> torch.Tensor:
    """``(*, 2, 3, 3)`` position and rotation covariances from ``(*, 6)`` log-variances."""
    variance = log_variance.exp().reshape(*log_variance.shape[:-1], 2, 3)
    return torch.diag_embed(variance)


def pose_covariance(log_variance: torch.Tensor, apr_error: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(*, 2, 3, 3)`` position (world, m²) and rotation (rad²) covariances of the online PE's
    poses, uncalibrated: the network's ``(*, 6)`` log-variances plus ``w b bᵀ`` of the state's APR
    error ``b (*, 6)`` (position, world; rotation vector), ``w (2,)`` per block (see the module docstring)."""
    blocks = apr_error.reshape(*apr_error.shape[:-1], 2, 3)
    return diagonal_covariance(log_variance) + weight.view(2, 1, 1) * blocks[..., :, None] * blocks[..., None, :]


def negative_log_likelihood(errors: torch.Tensor, log_variance: torch.Tensor, apr_error: torch.Tensor,
                            weight: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian negative log-likelihood (per component, without the constant) of errors
    ``(*, 6)`` under :func:`pose_covariance`: ``D + w b bᵀ`` per block, D diagonal, inverted and
    its determinant taken in closed form (Sherman–Morrison, the matrix determinant lemma)."""
    shape = (*errors.shape[:-1], 2, 3)
    e, b, variance = errors.reshape(shape), apr_error.reshape(shape), log_variance.exp().reshape(shape)
    w = weight.view(2)
    bb = (b.square() / variance).sum(-1)
    eb = (e * b / variance).sum(-1)
    ee = (e.square() / variance).sum(-1)
    denominator = 1.0 + w * bb
    mahalanobis = ee - w * eb.square() / denominator
    log_determinant = log_variance.reshape(shape).sum(-1) + torch.log(denominator)
    return 0.5 * (mahalanobis + log_determinant).mean() / 3.0


def _without_hypothesis(state_dict, prefix, *_) -> None:
    """A checkpoint from before the hypothesis weights: its covariances had none (w = 0)."""
    state_dict.setdefault(prefix + "apr_hypothesis_logit", torch.full((2,), -30.0))


def _refuse_the_decoupled_filter(state_dict, prefix, *_) -> None:
    """A checkpoint of the earlier online PE (independent position and rotation blocks, one error
    figure per block) has no weights for the coupled filter's network: a clear error, not a
    mismatch of tensor sizes."""
    phi = state_dict.get(prefix + "network.phi")
    if phi is not None and phi.shape != (6,):
        raise ConfigError("this online PE checkpoint is of the earlier, decoupled filter (before vipr's coupled "
                          "online PE); train the pe_online stage again (vipr pipeline --redo '[pe_online]')")


class OnlinePEModule(AbsolutePoseStage):
    """The online PE (see the module docstring).

    Args:
        hidden, fc_hidden: :class:`OnlineFusionNet`'s widths.
        lookahead: frames of look-ahead, 0 (the pose of frame n as frame n arrives) or 1 (once
            frame n+1 has arrived).
        alpha, beta: the pose loss's weights (paper §3.3's form).
        nll_weight: weight of the covariance's negative log-likelihood.
        truncate: frames between detaching the state in training (truncated BPTT).
        method: the name in metrics.json and the report (default ``pe_online``, or
            ``pe_online_lag0`` with lookahead 0).
        learning_rate: the optimiser's learning rate.
        hypothesis_learning_rate: the learning rate of the two hypothesis weights' logits (one
            scalar per block: at the network's rate they would barely move in a CPU recipe's
            few dozen steps).
        optimizer, lr_scheduler: the optimiser class and its arguments, and a scheduler.
    """

    stage = STAGE
    cpu_threads = 1

    def __init__(
        self,
        hidden: int = 64,
        fc_hidden: int = 32,
        lookahead: int = 1,
        alpha: float = 1.0,
        beta: float = 1.0,
        nll_weight: float = 0.1,
        truncate: int = 32,
        method: str | None = None,
        learning_rate: float = 3e-4,
        hypothesis_learning_rate: float = 0.05,
        optimizer: OptimizerCallable = torch.optim.Adam,
        lr_scheduler: LRSchedulerCallable | None = None,
    ):
        super().__init__(optimizer, lr_scheduler)
        if lookahead not in (0, 1):
            raise ConfigError(f"model.lookahead must be 0 or 1 frame, got {lookahead}")
        if truncate < 1:
            raise ConfigError(f"model.truncate must be at least 1 frame, got {truncate}")
        self.save_hyperparameters(ignore=NOT_HYPERPARAMETERS)
        self.network = OnlineFusionNet(hidden=hidden, fc_hidden=fc_hidden, lookahead=lookahead)
        # Multipliers of the position and rotation variances, from the last validation.
        self.register_buffer("variance_calibration", torch.ones(2))
        # The logit of the weight w of the "APR is right" hypothesis, per block (module docstring).
        self.apr_hypothesis_logit = torch.nn.Parameter(torch.zeros(2))
        self._register_load_state_dict_pre_hook(_without_hypothesis)
        self._register_load_state_dict_pre_hook(_refuse_the_decoupled_filter)
        self.register_buffer("has_statistics", torch.zeros((), dtype=torch.bool))
        self.evaluation = CovarianceEvaluation()
        self._validation_nees: list[torch.Tensor] = []

    @property
    def method(self) -> str:
        if self.hparams.get("method"):
            return self.hparams.method
        return "pe_online" if self.hparams.lookahead == 1 else "pe_online_lag0"

    def method_metrics(self) -> dict:
        # The error model the filter started from, as the EKF's metrics.json has it: a run of an
        # older model shows which it was (docs/methods.md, "The classical baselines").
        network = self.network
        apr_std = (network.bias_variance + network.white_variance).sqrt()
        return {"lookahead_frames": self.hparams.lookahead, "learned": True,
                "variance_calibration": self.variance_calibration.tolist(),
                "apr_hypothesis": self.apr_hypothesis.detach().tolist(),
                "error_model": {"absolute_position_std": apr_std[:3].tolist(),
                                "absolute_rotation_std": float(apr_std[3]),
                                "position_correlation": float(network.phi[0])}}

    def parameter_groups(self) -> list[dict]:
        others = [parameter for name, parameter in self.named_parameters() if name != "apr_hypothesis_logit"]
        return [{"params": others, "lr": self.hparams.learning_rate},
                {"params": [self.apr_hypothesis_logit], "lr": self.hparams.hypothesis_learning_rate}]

    @property
    def apr_hypothesis(self) -> torch.Tensor:
        """``(2,)`` the weight w of the "APR is right" hypothesis, position and rotation."""
        return torch.sigmoid(self.apr_hypothesis_logit)

    # -- scales ------------------------------------------------------------------------------
    def set_statistics(self, training: list, noise: NoiseModel) -> None:
        """The motion features' scales from the clean training tracks; then the network starts as
        the classical filter of ``noise`` (measured on the held-out frames: the training frames'
        errors are the APR's own images', far smaller than on a new path)."""
        steps = torch.cat([track.dp[1:] for track in training])
        turns = torch.cat([quaternion_log(track.dq[1:]) for track in training])
        net = self.network
        net.step_scale.fill_(float(steps.norm(dim=-1).median().clamp_min(1e-3)))
        net.turn_scale.fill_(float(turns.norm(dim=-1).median().clamp_min(1e-4)))
        net.initialise(noise)
        self.has_statistics.fill_(True)

    def on_fit_start(self) -> None:
        if not bool(self.has_statistics):
            datamodule = self.trainer.datamodule
            noise = datamodule.noise_model()
            self.set_statistics(datamodule.training_tracks(), noise)

    # -- the streams -------------------------------------------------------------------------
    def run(self, batch: dict, truncate: int | None = None) -> tuple[torch.Tensor, ...]:
        """The network over whole tracks or stretches: ``p (B, T', 3)``, ``q (B, T', 4)``,
        ``log_variance (B, T', 6)``, the state's APR error ``(B, T', 6)`` and the frames they
        belong to ``(B, T')``."""
        p, q, log_variance, apr_error = self.network(batch["z_p"], batch["z_q"], batch["dp"], batch["dq"],
                                                     truncate=truncate)
        return p, q, log_variance, apr_error, batch["frames"][:, :p.shape[1]]

    def _loss(self, p, q, log_variance, apr_error, batch):
        length = p.shape[1]
        p_true, q_true = batch["positions"][:, :length], batch["quaternions"][:, :length]
        pose = pose_loss(p.flatten(0, 1), q.flatten(0, 1), p_true.flatten(0, 1), q_true.flatten(0, 1),
                         alpha=self.hparams.alpha, beta=self.hparams.beta)
        errors = torch.cat([p - p_true, rotation_errors(q, q_true)], dim=-1).detach()
        nll = negative_log_likelihood(errors, log_variance, apr_error.detach(), self.apr_hypothesis)
        return pose + self.hparams.nll_weight * nll, pose, nll

    def training_step(self, batch: dict, batch_index: int) -> torch.Tensor:
        p, q, log_variance, apr_error, _ = self.run(batch, truncate=self.hparams.truncate)
        loss, pose, nll = self._loss(p, q, log_variance, apr_error, batch)
        size = batch["z_p"].shape[0]
        self.log("train/loss", loss, prog_bar=True, batch_size=size)
        self.log("train/pose_loss", pose, batch_size=size)
        self.log("train/nll", nll, batch_size=size)
        self.log("train/position_error_m", (p - batch["positions"][:, :p.shape[1]]).norm(dim=-1).mean(),
                 batch_size=size)
        return loss

    def _evaluate(self, batch: dict, prefix: str) -> None:
        p, q, log_variance, apr_error, frames = self.run(batch)
        if p.shape[1] == 0:
            return
        loss, _, _ = self._loss(p, q, log_variance, apr_error, batch)
        self.log(f"{prefix}/loss", loss, batch_size=1)
        length = p.shape[1]
        p_true, q_true = batch["positions"][0, :length], batch["quaternions"][0, :length]
        raw = pose_covariance(log_variance[0], apr_error[0], self.apr_hypothesis)
        if prefix == "val":
            errors = torch.cat([p[0] - p_true, rotation_errors(q[0], q_true)], dim=-1).view(length, 2, 3)
            self._validation_nees.append(nees(errors.flatten(0, 1), raw.flatten(0, 1)).view(length, 2))
            covariance = raw
        else:
            covariance = self.calibrated(raw)
        self.evaluation.update(batch["sequence"] * length, frames[0], p[0], q[0], p_true, q_true, covariance)

    def on_validation_epoch_start(self) -> None:
        super().on_validation_epoch_start()
        self._validation_nees = []

    def on_validation_epoch_end(self) -> None:
        super().on_validation_epoch_end()
        if self._validation_nees and not self.trainer.sanity_checking:
            values = torch.cat(self._validation_nees).double()
            # The factor that puts 95 % of the validation frames inside the 95 % ellipsoid.
            factor = torch.quantile(values, 0.95, dim=0) / CHI2_3[95]
            self.variance_calibration.copy_(factor.clamp_min(1e-6).to(self.variance_calibration))
            self.log("val/variance_calibration_position", float(factor[0]))
            self.log("val/apr_hypothesis_position", float(self.apr_hypothesis[0]))
            consistency = self.evaluation.consistency()["overall"]
            self.log("val/position_coverage_95_uncalibrated", consistency["position_coverage_95"])

    def streaming_step(self, state, z_p, z_q, dp, dq):
        """One frame as :meth:`OnlineFusionNet.step`, with the covariance calibrated:
        ``(state, p, q, covariance (B, 2, 3, 3))``."""
        return self.streaming_update(state, self.network.predict(state, dp, dq), z_p, z_q)

    def streaming_update(self, state, prior, z_p, z_q):
        """The second half of :meth:`streaming_step`: :meth:`OnlineFusionNet.update` of a
        :meth:`OnlineFusionNet.predict` with the APR's pose, the covariance calibrated."""
        state, p, q, log_variance = self.network.update(state, prior, z_p, z_q)
        return state, p, q, self.calibrated(pose_covariance(log_variance, self.network.apr_error(state),
                                                            self.apr_hypothesis))

    def start_covariance(self, batch: int) -> torch.Tensor:
        """``(batch, 2, 3, 3)``: the calibrated covariance of a stream's first pose with lookahead 0
        (the APR's alone, no APR error known yet)."""
        log_variance = self.network.start_log_variance(batch)
        return self.calibrated(pose_covariance(log_variance, torch.zeros_like(log_variance), self.apr_hypothesis))

    def calibrated(self, covariance: torch.Tensor) -> torch.Tensor:
        """``(*, 2, 3, 3)`` covariances scaled by the validation's factor per block (module docstring)."""
        return covariance * self.variance_calibration.view(2, 1, 1)
