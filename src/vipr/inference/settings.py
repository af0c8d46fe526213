"""How frames became each stage's input in training, so that inference prepares them identically.

The APR's image size and crop and the RPR's flow (backend, weights, preprocessing, units) are
recorded in their checkpoints (:mod:`vipr.stages.checkpoints`, ``vipr_data``); the PE's
checkpoint records which APR and RPR checkpoints it was trained on.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from vipr.core.errors import ConfigError
from vipr.flow.settings import FlowSettings
from vipr.stages import checkpoints


@dataclass(frozen=True)
class InputSettings:
    """The preprocessing of the APR images and of the RPR flow.

    Attributes:
        short_side: APR frames are resized so that their shorter side has this length (area
            filter, :func:`vipr.core.images.load_rgb`); None keeps the size.
        crop: side of the APR's centre crop (``WindowAugmentation(train=False)``); None: the whole
            resized frame.
        flow: the RPR run's flow section (backend, weights, options, its own short_side and crop,
            units).
        image_size: ``(H, W)`` of the encoder's input (the crop, or the resized frame), where known.
    """

    short_side: int | None
    crop: int | None
    flow: FlowSettings
    image_size: tuple[int, int] | None = None

    def to_dict(self) -> dict:
        return {"short_side": self.short_side, "crop": self.crop, "image_size": self.image_size,
                "flow": dataclasses.asdict(self.flow)}


def stage_settings(path: str | Path, stage: str, *, key: str) -> dict:
    """The recorded input preparation of the ``stage`` checkpoint at ``path``."""
    return checkpoints.data_settings(checkpoints.read_stage_checkpoint(path, stage, key=key), key=key, path=path)


def input_settings(apr_checkpoint: str | Path, rpr_checkpoint: str | Path) -> InputSettings:
    """The APR's image settings and the RPR's flow settings of two stage checkpoints."""
    apr = stage_settings(apr_checkpoint, "apr", key="apr_checkpoint")
    rpr = stage_settings(rpr_checkpoint, "rpr", key="rpr_checkpoint")
    if rpr.get("flow") is None:
        raise ConfigError(f"rpr_checkpoint {rpr_checkpoint}: a stage trained without zone features")
    size = apr.get("image_size")
    return InputSettings(short_side=apr.get("short_side"), crop=apr.get("crop"), flow=FlowSettings(**rpr["flow"]),
                         image_size=tuple(size) if size else None)


def pe_stage_checkpoints(pe_checkpoint: str | Path, stage: str = "pe") -> tuple[str, str]:
    """The APR and RPR checkpoints the PE (``stage``: ``pe`` or ``pe_online``) at ``pe_checkpoint`` was trained on."""
    settings = stage_settings(pe_checkpoint, stage, key="pe_checkpoint")
    apr, rpr = settings.get("apr_checkpoint"), settings.get("rpr_checkpoint")
    if not apr or not rpr:
        raise ConfigError(f"pe_checkpoint {pe_checkpoint}: it names no APR/RPR checkpoint; give --apr_checkpoint "
                          "and --rpr_checkpoint")
    return apr, rpr
