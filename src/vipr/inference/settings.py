"""How frames became each stage's input in training, so that inference prepares them identically.

The APR's image size (``data.short_side``, ``data.crop``) and the RPR's flow section
(``data.flow``: backend, weights, preprocessing, units) are DataModule settings, not model
hyper-parameters. They are read, in this order, from

1. the checkpoint: ``checkpoint["PoseDataModule"]["settings"]`` (written by
   :meth:`vipr.data.datamodule.PoseDataModule.state_dict`), or
2. the run folder's ``config.yaml`` beside ``checkpoints/`` (``runs/<name>/config.yaml``, the
   fit's resolved config, DESIGN.md §5): ``data.init_args.{short_side, crop, flow}``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from vipr.core.errors import ConfigError
from vipr.flow.settings import FlowSettings
from vipr.stages.checkpoints import read_checkpoint


@dataclass(frozen=True)
class InputSettings:
    """The preprocessing of the APR images and of the RPR flow.

    Attributes:
        short_side: APR frames are resized so that their shorter side has this length (area
            filter, :func:`vipr.data.images.load_rgb`); None keeps the size.
        crop: side of the APR's centre crop (``WindowAugmentation(train=False)``).
        flow: the RPR run's flow section (backend, weights, options, its own short_side and crop,
            units).
    """

    short_side: int | None
    crop: int
    flow: FlowSettings

    def to_dict(self) -> dict:
        return {"short_side": self.short_side, "crop": self.crop, "flow": dataclasses.asdict(self.flow)}


def data_settings(checkpoint_path: str | Path, *, key: str) -> dict:
    """``{"short_side", "crop", "flow", …}`` of the DataModule a stage checkpoint was trained with.

    Raises:
        ConfigError: neither the checkpoint nor its run folder's ``config.yaml`` records them.
    """
    path = Path(checkpoint_path).expanduser()
    checkpoint = read_checkpoint(path, key=key)
    stored = checkpoint.get("PoseDataModule", {}).get("settings")
    if isinstance(stored, dict):
        return stored
    run_folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    config_path = run_folder / "config.yaml"
    if not config_path.is_file():
        raise ConfigError(f"{key} {path}: the checkpoint does not record its data settings and there is no "
                          f"{config_path} (the run folder's config.yaml) to read them from")
    try:
        config = yaml.safe_load(config_path.read_text())
        data = config["data"].get("init_args", config["data"])
    except (yaml.YAMLError, KeyError, TypeError, AttributeError) as error:
        raise ConfigError(f"{config_path}: expected a vipr run config with a data section ({error})") from None
    return data


def flow_settings(data: dict) -> FlowSettings:
    """The ``data.flow`` section as :class:`FlowSettings` (None or missing: the defaults)."""
    flow = data.get("flow") or {}
    known = {field.name for field in dataclasses.fields(FlowSettings)}
    return FlowSettings(**{name: value for name, value in flow.items() if name in known})


def input_settings(apr_checkpoint: str | Path, rpr_checkpoint: str | Path) -> InputSettings:
    """The APR's image settings and the RPR's flow settings of two stage checkpoints."""
    apr = data_settings(apr_checkpoint, key="apr_checkpoint")
    rpr = data_settings(rpr_checkpoint, key="rpr_checkpoint")
    if "crop" not in apr:
        raise ConfigError(f"apr_checkpoint {apr_checkpoint}: its data settings have no crop")
    return InputSettings(short_side=apr.get("short_side"), crop=int(apr["crop"]), flow=flow_settings(rpr))
