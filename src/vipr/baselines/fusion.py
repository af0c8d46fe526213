"""The classical fusion baseline run on tested stages: ``vipr fuse``, and the pipeline's ``fusion_ekf`` stage.

None of the paper's methods is a classical filter; this is the baseline a reviewer would ask for.
It fuses the two stages' test outputs as ``vipr test`` leaves them
(:mod:`vipr.runs.artifacts`): the APR's absolute poses of frames t and the RPR's relative poses
of frame t → t+1 in camera t's axes, with the EKF and smoother of :mod:`vipr.baselines.ekf`.

Noise estimation (:func:`estimate_noise`) is honest, never from the test split: the APR and RPR
predictions of the held-out **validation** windows (frames neither stage trained on) come from
the PE's input DataModule (:class:`~vipr.stages.pe_inputs.StageInputsDataModule`, same cache,
so a pipeline that ran the PE computes nothing new), and their residuals against the truth give
the variances and correlations (:func:`vipr.core.noise.noise_from_residuals`). The
stage checkpoints record the dataset and the split they were trained with.
"""

from __future__ import annotations

from pathlib import Path

import torch

from vipr.baselines.ekf import DEFAULT_LAG, fuse_sequence
from vipr.core.noise import NoiseModel, noise_from_residuals
from vipr.core.errors import ConfigError, DataError
from vipr.core.geometry import matrix_to_quaternion, quaternion_to_matrix
from vipr.runs.artifacts import (ABSOLUTE_COLUMNS, RELATIVE_COLUMNS, MethodRun, Predictions, ground_truth,
                                 read_metrics, read_predictions, tested_dataset)
from vipr.stages.metrics import CovarianceEvaluation

METHOD = "fusion_ekf"
# How the registry names this module's pipeline function (vipr.methods.builtin).
COMPUTE = f"{__name__}:fuse_stage"
IDENTITY = torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)


def method_name(lag: int | None) -> str:
    """The report key of the EKF at ``lag``: the registered EKF method of that lag
    (:mod:`vipr.methods.builtin`: ``fusion_ekf`` at 1, ``fusion_ekf_causal`` at 0,
    ``fusion_ekf_rts`` over the whole sequence), else ``fusion_ekf_lag<k>``."""
    from vipr.methods import registered

    for method in registered().values():
        if method.compute == COMPUTE and method.compute_options.get("lag", DEFAULT_LAG) == lag:
            return next(iter(method.rows))
    return f"{METHOD}_lag{lag}"


def fuse_predictions(apr: Predictions, rpr: Predictions, noise: NoiseModel, lag: int | None = DEFAULT_LAG
                     ) -> dict[str, tuple[list[int], torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Fuse per sequence: ``sequence → (frames, p (N, 3), q (N, 4), covariance (N, 2, 3, 3))``
    over the APR's frames (:func:`~vipr.baselines.ekf.fuse_sequence`)."""
    result = {}
    for sequence, rows in apr.items():
        frames = sorted(rows)
        values = torch.stack([rows[frame] for frame in frames])
        relative = rpr.get(sequence, {})
        connected = torch.tensor([b == a + 1 and a in relative for a, b in zip(frames[:-1], frames[1:])],
                                 dtype=torch.bool)
        links = (torch.stack([relative[a] if bool(ok) else IDENTITY for a, ok in zip(frames[:-1], connected)])
                 if len(frames) > 1 else torch.zeros(0, 7, dtype=torch.float64))
        p, R, covariance = fuse_sequence(values[:, :3], quaternion_to_matrix(values[:, 3:]), links[:, :3],
                                         quaternion_to_matrix(links[:, 3:]), noise, lag=lag, connected=connected)
        result[sequence] = (frames, p, matrix_to_quaternion(R), covariance)
    return result


def estimate_noise(apr_run: str | Path, rpr_run: str | Path, device: str = "cpu") -> NoiseModel:
    """The noise model from the APR's and RPR's errors on the held-out validation windows."""
    from vipr.data.settings import DatasetSettings
    from vipr.stages.pe_inputs import StageInputsDataModule
    from vipr.stages.checkpoints import data_settings, read_stage_checkpoint

    apr_run, rpr_run = Path(apr_run), Path(rpr_run)
    apr_checkpoint, rpr_checkpoint = apr_run / "checkpoints" / "last.ckpt", rpr_run / "checkpoints" / "last.ckpt"
    for flag, path in (("--apr", apr_checkpoint), ("--rpr", rpr_checkpoint)):
        if not path.is_file():
            raise ConfigError(f"{flag} {path.parent.parent}: no checkpoints/last.ckpt (needed to estimate the noise "
                              "on the validation frames; or pass --noise FILE)")
    trained = data_settings(read_stage_checkpoint(apr_checkpoint, "apr", key="--apr"), key="--apr", path=apr_checkpoint)
    if trained["validation"] != "holdout":
        raise ConfigError(f"--apr {apr_run}: trained with dataset.validation {trained['validation']!r}; the noise is "
                          "estimated on held-out training frames (validation: holdout), never on the test split")
    dataset = DatasetSettings(**trained["dataset"], validation="holdout", holdout_fraction=trained["holdout_fraction"],
                              holdout_segments=trained.get("holdout_segments", 1), cache_dir=trained.get("cache_dir"), num_workers=0)
    inputs = StageInputsDataModule(dataset, str(apr_checkpoint), str(rpr_checkpoint), remedy="none")
    inputs.device = torch.device(device)
    inputs.setup("validate")
    if len(inputs.windows.get("validation", [])) < 3:
        raise DataError(f"{dataset.root}: {len(inputs.windows.get('validation', []))} validation windows "
                        f"(holdout_fraction {dataset.holdout_fraction}); the noise estimate needs at least 3")
    absolute, relative = inputs.validation_residuals()
    return noise_from_residuals(absolute, relative, source=f"validation windows (holdout) of {apr_run} and {rpr_run}")


def fuse_runs(apr_run: str | Path, rpr_run: str | Path, out: str | Path, *, lag: int | None = DEFAULT_LAG,
              noise: NoiseModel | None = None, dataset: dict | None = None, device: str = "cpu") -> dict:
    """Fuse two tested runs' predictions and write ``metrics.json`` and ``predictions/test.csv`` into ``out``.

    Args:
        apr_run, rpr_run: tested run folders of the APR and RPR stages.
        out: the fusion's run folder (``<pipeline out>/fusion_ekf``); the report reads it.
        lag: look-ahead in frames (see :func:`vipr.baselines.ekf.fuse_sequence`); the default 1 is ViPR's.
        noise: the error model; default: :func:`estimate_noise` on the validation windows.
        dataset: ``{root, format, scenes}`` for the ground truth; default: the APR run's test dataset.

    Returns:
        The metrics written (``position_median_m``, ``orientation_median_deg``, ``noise``, …).
    """
    apr_run, rpr_run, out = Path(apr_run), Path(rpr_run), Path(out)
    apr = read_predictions(apr_run / "predictions" / "test.csv", ABSOLUTE_COLUMNS)
    rpr = read_predictions(rpr_run / "predictions" / "test.csv", RELATIVE_COLUMNS)
    if noise is None:
        noise = estimate_noise(apr_run, rpr_run, device=device)
    fused = fuse_predictions(apr, rpr, noise, lag=lag)
    dataset = dataset or tested_dataset([MethodRun("apr", apr_run, read_metrics(apr_run))])
    truth = ground_truth(dataset["root"], dataset.get("format", "7scenes"), dataset.get("scenes"))
    evaluation = CovarianceEvaluation()
    for sequence, (frames, p, q, covariance) in fused.items():
        source = apr_run / "predictions" / "test.csv"
        if sequence not in truth:
            raise DataError(f"{source}: sequence {sequence!r} is not in the test split of {dataset['root']}")
        positions, quaternions, _ = truth[sequence]
        if max(frames) >= len(positions):
            raise DataError(f"{source}: frame {max(frames)} beyond {sequence}'s {len(positions)} frames")
        index = torch.tensor(frames)
        evaluation.update([sequence] * len(frames), index, p, q, positions[index].double(), quaternions[index].double(),
                          covariance)
    extra = {"stage": "fusion", "method": method_name(lag), "lag": "all" if lag is None else lag,
             "lookahead_frames": lag, "learned": False,
             "dataset": dataset, "apr_run": str(apr_run), "rpr_run": str(rpr_run), "noise": noise.as_dict()}
    return evaluation.write(out, "test", extra)


def fuse_stage(inputs: dict[str, Path], folder: Path, dataset: dict, *, lag: int | None) -> None:
    """The pipeline's EKF methods (:mod:`vipr.methods.builtin`): fuse the ``apr`` and ``rpr`` run folders."""
    fuse_runs(inputs["apr"], inputs["rpr"], folder, lag=lag, dataset=dataset)


def parse_lag(text: str) -> int | None:
    """``--lag``: ``0`` (causal), a number of frames, or ``all`` (None: the RTS smoother)."""
    if text == "all":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise ConfigError(f"--lag {text!r}: expected 0 (causal), a number of frames, or 'all' (RTS smoother)")
    return value
