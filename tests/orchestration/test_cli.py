"""The vipr command line: dispatch, help, config composition, user-facing errors."""

import os
from pathlib import Path

import launcher
import pytest
import yaml

from vipr.orchestration import cli
from vipr.orchestration.commands import STREAMING_PREDICT, TOOLS, tool_parser

TESTS = Path(__file__).parents[1]


def write_configs(tmp_path):
    (tmp_path / "trainer").mkdir()
    (tmp_path / "trainer" / "cpu.yaml").write_text(
        "accelerator: cpu\nmax_epochs: 1\nenable_progress_bar: false\nenable_model_summary: false\n"
        "logger: false\nenable_checkpointing: false\n"
    )
    (tmp_path / "base.yaml").write_text(
        "trainer: trainer/cpu.yaml\n"
        "model:\n  class_path: tiny_lightning.TinyRegressor\n  init_args:\n    width: 4\n"
        "data:\n  class_path: tiny_lightning.TinyData\n"
    )
    (tmp_path / "overlay.yaml").write_text(
        "trainer:\n  max_epochs: 3\nmodel:\n  init_args:\n    width: ${trainer.max_epochs}\n"
    )
    return tmp_path / "base.yaml", tmp_path / "overlay.yaml"


def test_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in [*cli.LIGHTNING_COMMANDS, *cli.TOOLS]:
        assert f"  {name} " in out


def help_of(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*args, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("name", [*TOOLS, "predict"])
def test_every_tool_help_exits_0_and_lists_every_option(name, capsys):
    if name == "cache-flow":
        text = help_of([name], capsys)
        assert "vipr cache-flow --config CONFIG" in text and "--trainer.max_epochs" in text
        return
    out = help_of([name], capsys)
    parser = tool_parser(name, STREAMING_PREDICT if name == "predict" else TOOLS[name])
    options = {option for action in parser._actions for option in action.option_strings if option.startswith("--")}
    assert options and all(option in out for option in options), sorted(option for option in options if option not in out)
    assert f"usage: vipr {name}" in out


def test_lightning_help_shows_the_dataset_optimizer_and_scheduler(capsys):
    out = help_of(["fit", "--config", str(TESTS.parent / "configs" / "apr_quickstart.yaml")], capsys)
    for option in ("--dataset.root", "--dataset.flow.backend", "--checkpoint.interval_minutes", "--nonfinite.action"):
        assert option in out
    with pytest.raises(SystemExit):
        cli.main(["fit", "--model.help", "vipr.stages.apr.APRModule"])
    model_help = capsys.readouterr().out
    assert "--model.optimizer OPTIMIZER" in model_help and "--model.lr_scheduler LR_SCHEDULER" in model_help
    with pytest.raises(SystemExit):
        cli.main(["fit", "--config", str(TESTS.parent / "configs" / "apr_quickstart.yaml"), "--print_config"])
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["init_args"]["optimizer"]["class_path"] == "torch.optim.Adam"
    assert "lr_scheduler" in printed["model"]["init_args"] and printed["dataset"]["root"] == "data/quickstart"


def test_unknown_command(capsys):
    assert cli.main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_configs_compose_and_interpolate(tmp_path, capsys):
    base, overlay = write_configs(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["fit", "--config", str(base), "--config", str(overlay), "--print_config"])
    assert exit_info.value.code == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["trainer"]["max_epochs"] == 3  # the later file wins
    assert printed["trainer"]["accelerator"] == "cpu"  # the nested trainer file was read
    assert printed["model"]["init_args"]["width"] == 3  # OmegaConf interpolation


def test_fit_runs_a_lightning_module(tmp_path):
    base, _ = write_configs(tmp_path)
    args = ["fit", "--config", str(base), "--trainer.default_root_dir", str(tmp_path / "run")]
    assert cli.main(args) == 0
    assert (tmp_path / "run" / "config.yaml").exists()
    # Rerunning into the same folder (a requeued job) must not fail on the saved config.
    assert cli.main(args) == 0


@pytest.mark.parametrize("module", ["TinyRegressor", "TinyRegressorWithoutHyperparameters"])
def test_a_fit_goes_on_to_test_its_last_checkpoint_in_the_same_command(tmp_path, module):
    """What vipr pipeline runs per stage (run_lightning_cli's test_after_fit): the test of last.ckpt
    on a fresh module of the saved hyperparameters, or on the fitted module if it saves none."""
    import torch

    from vipr.orchestration.lightning_cli import run_lightning_cli

    write_configs(tmp_path)
    (tmp_path / "stage.yaml").write_text(f"trainer: trainer/cpu.yaml\nmodel:\n  class_path: tiny_lightning.{module}\n"
                                         "  init_args:\n    width: 5\ndata:\n  class_path: tiny_lightning.TinyData\n")
    run = tmp_path / "run"
    checkpoint = run / "checkpoints" / "last.ckpt"
    done = run_lightning_cli(["fit", "--config", str(tmp_path / "stage.yaml"), "--trainer.enable_checkpointing", "true",
                              "--trainer.default_root_dir", str(run)], test_after_fit=checkpoint)
    # The trainer's module is the one its last run (the test) ran.
    tested = done.trainer.lightning_module
    assert done.trainer.state.fn == "test" and "test/loss" in done.trainer.callback_metrics
    assert torch.equal(tested.net.weight, torch.load(checkpoint, weights_only=True)["state_dict"]["net.weight"])
    assert (tested is done.model) == (module == "TinyRegressorWithoutHyperparameters")


def run_vipr(*args, cwd=None):
    """Run the console entry point in a process of its own, as a user would (tests/launcher.py)."""
    return launcher.run([str(arg) for arg in args], env={**os.environ, "PYTHONPATH": str(TESTS)}, cwd=cwd,
                        timeout=120)


def test_user_errors_are_one_line_and_exit_2(tmp_path):
    base, _ = write_configs(tmp_path)
    result = run_vipr("fit", "--config", base, "--data.init_args.root", tmp_path / "nowhere",
                      "--trainer.default_root_dir", tmp_path / "run")
    assert result.returncode == 2
    last_line = result.stderr.strip().splitlines()[-1]
    assert last_line.startswith("vipr: error: ") and "nowhere: no such dataset root" in last_line
    assert "Traceback" not in result.stderr


def test_console_script_help():
    result = run_vipr("--help")
    assert result.returncode == 0
    assert "synth" in result.stdout and "fit" in result.stdout


def test_synth_command_errors_exit_2(tmp_path):
    result = run_vipr("synth", "--preset", "nope", "--out", tmp_path / "out")
    assert result.returncode == 2
    assert result.stderr.strip() == ("vipr: error: unknown preset 'nope'; choose one of: quickstart, industry1, "
                                     "industry2, industry3, sevenscenes")
    assert not (tmp_path / "out").exists()


def test_synthetic_data_loads_with_the_seven_scenes_reader(synthetic_root):
    from vipr.data import make_windows, read_sequences

    train = read_sequences(synthetic_root, "7scenes", "train")
    test = read_sequences(synthetic_root, "7scenes", "test")
    assert len(train) == 2 and len(test) == 1
    assert all(sequence.intrinsics is not None and sequence.intrinsics.width == 64 for sequence in train + test)
    assert {sequence.metadata["split"] for sequence in train} == {"train"}
    assert len(make_windows(test)) == len(test[0]) - 3


def test_a_config_with_a_moved_class_path_is_told_the_new_one():
    from vipr.orchestration.parsing import condensed_parse_error

    line = condensed_parse_error("Parser key \"data\": Problem with given class_path "
                                 "'vipr.data.stage_inputs.StageInputsDataModule': module 'vipr.data' has no attribute "
                                 "'stage_inputs'")
    assert "\n" not in line and line.endswith("vipr.data.stage_inputs.… is now vipr.stages.pe_inputs.…")
