"""Every YAML under configs/ parses with the schema of its place in the layout.

Top level: the entry points, experiments (``vipr fit --config``: a recipe, a dataset and run
folders) and pipelines (``vipr pipeline --config``); the parts in folders: ``recipes/`` (how a
method is trained, no dataset), ``datasets/`` (dataset sections, no recipe), ``pipelines/`` (stage
plans of recipes), ``sweeps/`` (``vipr sweep --config``) and ``overlays/`` (added after any stage config).
"""

from pathlib import Path

import pytest

from vipr.data.settings import DatasetSettings
from vipr.methods import get
from vipr.orchestration.commands import TOOLS, tool_parser
from vipr.orchestration.lightning_cli import run_lightning_cli
from vipr.orchestration.plan import read_plan
from vipr.core.errors import ConfigError
from vipr.orchestration.parsing import expand_recipes, read_yaml
from vipr.orchestration.parsing import tool_parser as bare_parser
from vipr.orchestration.sweep import load_sweep

CONFIGS = Path(__file__).parents[2] / "configs"
TOP = sorted(CONFIGS.glob("*.yaml"))
STAGE_CONFIGS = [path for path in TOP if "recipe" in read_yaml(path)]
PIPELINES = [path for path in TOP if "stages" in read_yaml(path)]
OVERLAYS = sorted((CONFIGS / "overlays").glob("*.yaml"))
RECIPES = sorted((CONFIGS / "recipes").rglob("*.yaml"))
DATASETS = sorted((CONFIGS / "datasets").glob("*.yaml"))


def instantiate(*configs: Path, tmp_path: Path):
    args = [item for config in configs for item in ("--config", str(config))]
    return run_lightning_cli([*args, "--trainer.default_root_dir", str(tmp_path)], run=False)


def test_every_top_level_config_is_a_stage_config_or_a_pipeline():
    assert len(STAGE_CONFIGS) >= 9 and len(PIPELINES) >= 2 and OVERLAYS
    assert sorted(STAGE_CONFIGS + PIPELINES) == TOP
    assert not set(STAGE_CONFIGS) & set(PIPELINES)
    assert {path.name for path in CONFIGS.iterdir() if path.is_dir()} == {"datasets", "pipelines", "sweeps", "overlays",
                                                                          "recipes"}


def test_recipes_name_no_dataset_and_datasets_no_recipe():
    """A recipe says how a method trains; which data and where the run goes is an experiment's or a pipeline's."""
    assert len(RECIPES) >= 14
    for recipe in RECIPES:
        values = read_yaml(recipe)
        assert "dataset" not in values and "default_root_dir" not in values.get("trainer", {}), recipe
        for section in ("model", "data"):
            assert not {"apr_checkpoint", "rpr_checkpoint"} & set(values.get(section, {}).get("init_args", {})), recipe
    for dataset in DATASETS:
        assert "recipe" not in read_yaml(dataset)
    for experiment in STAGE_CONFIGS:
        values = read_yaml(experiment)
        assert set(values) <= {"recipe", "dataset", "trainer", "model", "data"} and "class_path" not in str(values)


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda path: f"{path.parent.name}-{path.stem}")
def test_a_recipe_with_one_dataset_file_is_a_stage(recipe, tmp_path):
    """A new dataset needs one dataset file: any recipe runs on it."""
    section = get(recipe.stem).checkpoints  # the section a pipeline gives the APR and RPR checkpoints
    checkpoints = [argument for source in ("apr", "rpr") for argument in
                   (f"--{section}.init_args.{source}_checkpoint", str(tmp_path / source / "last.ckpt"))] if section else []
    cli = run_lightning_cli(["--config", str(recipe), "--dataset", str(CONFIGS / "datasets" / "industry1.yaml"),
                             "--trainer.default_root_dir", str(tmp_path), *checkpoints], run=False)
    assert cli.model is not None and cli.datamodule.dataset.root == "data/industry1"


def test_recipes_apply_before_the_file_that_names_them(tmp_path):
    (tmp_path / "base.yaml").write_text("trainer: {max_epochs: 3}\n")
    (tmp_path / "middle.yaml").write_text("recipe: base.yaml\n")
    (tmp_path / "top.yaml").write_text("recipe: [middle.yaml]\n")
    expanded = expand_recipes(["fit", "--config", str(tmp_path / "top.yaml"), "--trainer.max_epochs", "2"])
    assert expanded == ["fit", "--config", str(tmp_path / "base.yaml"), "--config", str(tmp_path / "middle.yaml"),
                        "--config", str(tmp_path / "top.yaml"), "--trainer.max_epochs", "2"]
    cli = instantiate(CONFIGS / "posenet_quickstart.yaml", tmp_path=tmp_path)
    assert cli.model.hparams.frames == 1 and cli.model.hparams.backbone == "resnet18"  # posenet over the APR's recipe


@pytest.mark.parametrize("text, expected", [
    ("recipe: nowhere.yaml\n", "recipe nowhere.yaml does not exist"),
    ("recipe: top.yaml\n", "names itself"),
    ("recipe: {a: 1}\n", "recipe must be a file or a list of files"),
])
def test_a_bad_recipe_is_a_clear_error(tmp_path, text, expected):
    (tmp_path / "top.yaml").write_text(text)
    with pytest.raises(ConfigError, match=expected):
        expand_recipes(["--config", str(tmp_path / "top.yaml")])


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
    assert named <= set(RECIPES)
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
