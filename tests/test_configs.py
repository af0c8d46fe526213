"""Every YAML under configs/ parses with the schema of its place in the layout.

Top level: the entry points, stage configs (``vipr fit --config``) and pipelines (``vipr pipeline
--config``); the parts in folders: ``datasets/`` (dataset sections), ``pipelines/`` (stage plans),
``sweeps/`` (``vipr sweep --config``) and ``overlays/`` (added after any stage config).
"""

from pathlib import Path

import pytest

from vipr.data.settings import DatasetSettings
from vipr.orchestration.commands import TOOLS, tool_parser
from vipr.orchestration.lightning_cli import run_lightning_cli
from vipr.orchestration.plan import read_plan
from vipr.orchestration.parsing import read_yaml
from vipr.orchestration.parsing import tool_parser as bare_parser
from vipr.orchestration.sweep import load_sweep

CONFIGS = Path(__file__).parents[1] / "configs"
TOP = sorted(CONFIGS.glob("*.yaml"))
STAGE_CONFIGS = [path for path in TOP if "model" in read_yaml(path)]
PIPELINES = [path for path in TOP if "stages" in read_yaml(path)]
OVERLAYS = sorted((CONFIGS / "overlays").glob("*.yaml"))


def instantiate(*configs: Path, tmp_path: Path):
    args = [item for config in configs for item in ("--config", str(config))]
    return run_lightning_cli([*args, "--trainer.default_root_dir", str(tmp_path)], run=False)


def test_every_top_level_config_is_a_stage_config_or_a_pipeline():
    assert len(STAGE_CONFIGS) >= 9 and len(PIPELINES) >= 2 and OVERLAYS
    assert sorted(STAGE_CONFIGS + PIPELINES) == TOP
    assert not set(STAGE_CONFIGS) & set(PIPELINES)
    assert {path.name for path in CONFIGS.iterdir() if path.is_dir()} == {"datasets", "pipelines", "sweeps", "overlays"}


@pytest.mark.parametrize("config", STAGE_CONFIGS, ids=lambda path: path.stem)
def test_stage_config_instantiates(config, tmp_path):
    cli = instantiate(config, tmp_path=tmp_path)
    assert cli.model is not None and cli.datamodule is not None
    assert cli.trainer.default_root_dir == str(tmp_path)
    # The dataset section comes from configs/datasets/, stated once for all its stages.
    assert cli.datamodule.dataset == DatasetSettings.from_dict(read_yaml(CONFIGS / read_yaml(config)["dataset"]))


@pytest.mark.parametrize("overlay", OVERLAYS, ids=lambda path: path.stem)
def test_overlay_composes_with_a_stage(overlay, tmp_path):
    cli = instantiate(CONFIGS / "apr_quickstart.yaml", overlay, tmp_path=tmp_path)
    assert cli.trainer.max_epochs >= 1
    assert cli.datamodule.root == Path("data/quickstart")  # the rest of the dataset section stays


@pytest.mark.parametrize("config", PIPELINES, ids=lambda path: path.stem)
def test_pipeline_config_parses_and_names_only_stage_configs(config):
    parser = tool_parser("pipeline", TOOLS["pipeline"])
    options = parser.instantiate_classes(parser.parse_args(["--config", str(config)]))
    planned = read_plan(options.stages)
    assert {"apr", "rpr", "pe"} <= set(planned)
    named = {path for plan in planned.values() for path in plan.configs}
    assert named <= set(STAGE_CONFIGS)
    assert options.dataset == DatasetSettings.from_dict(read_yaml(CONFIGS / read_yaml(config)["dataset"]))


@pytest.mark.parametrize("path", sorted((CONFIGS / "datasets").glob("*.yaml")), ids=lambda path: path.stem)
def test_dataset_sections_parse_and_are_used(path):
    parser = bare_parser("test", "")
    parser.add_argument("--dataset", type=DatasetSettings)
    assert parser.instantiate_classes(parser.parse_args(["--dataset", str(path)])).dataset.root
    users = [config for config in TOP if read_yaml(config).get("dataset") == f"datasets/{path.name}"]
    assert users


@pytest.mark.parametrize("path", sorted((CONFIGS / "sweeps").glob("*.yaml")), ids=lambda path: path.stem)
def test_sweep_files_parse(path):
    sweep = load_sweep(path)
    assert sweep.points() and all(config in STAGE_CONFIGS for config in sweep.configs)
