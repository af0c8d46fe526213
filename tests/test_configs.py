"""Every YAML under configs/ instantiates (model, data and trainer) through vipr's CLI."""

from pathlib import Path

import pytest

from vipr.orchestration.cli import run_lightning_cli

CONFIGS = Path(__file__).parents[1] / "configs"
# sweep_*.yaml are sweep files (vipr sweep), checked in tests/test_sweep.py.
# Pipeline configs (vipr pipeline) have a top-level `stages` key; they are checked below.
PIPELINE_CONFIGS = sorted(path for path in CONFIGS.glob("*.yaml") if "\nstages:" in path.read_text())
STAGE_CONFIGS = sorted(path for path in CONFIGS.glob("*.yaml")
                       if not path.name.startswith("sweep_") and path not in PIPELINE_CONFIGS)
OVERLAYS = sorted((CONFIGS / "overlays").glob("*.yaml"))


def instantiate(*configs: Path, tmp_path: Path):
    args = [item for config in configs for item in ("--config", str(config))]
    return run_lightning_cli([*args, "--trainer.default_root_dir", str(tmp_path)], run=False)


def test_there_are_configs():
    assert len(STAGE_CONFIGS) >= 9 and OVERLAYS


@pytest.mark.parametrize("config", STAGE_CONFIGS, ids=lambda path: path.stem)
def test_stage_config_instantiates(config, tmp_path):
    cli = instantiate(config, tmp_path=tmp_path)
    assert cli.model is not None and cli.datamodule is not None
    assert cli.trainer.default_root_dir == str(tmp_path)


@pytest.mark.parametrize("overlay", OVERLAYS, ids=lambda path: path.stem)
def test_overlay_composes_with_a_stage(overlay, tmp_path):
    cli = instantiate(CONFIGS / "apr_quickstart.yaml", overlay, tmp_path=tmp_path)
    assert cli.trainer.max_epochs >= 1


@pytest.mark.parametrize("config", PIPELINE_CONFIGS, ids=lambda path: path.stem)
def test_pipeline_config_reads(config, monkeypatch):
    from vipr.orchestration.pipeline import read_config

    monkeypatch.chdir(CONFIGS.parent)
    settings = read_config(config)
    assert {"apr", "rpr", "pe"} <= set(settings.stages)
