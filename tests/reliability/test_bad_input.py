"""Bad command-line and config input: one `vipr: error:` line naming the key or path, exit status 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from reliability_helpers import CONFIGS, subprocess_env, tiny_config

from vipr.orchestration.cli import main


def rpr(tmp_path, *extra):
    return ["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--trainer.logger", "false", "--trainer.default_root_dir", str(tmp_path / "run"), *extra]


def write(path, text):
    path.write_text(text)
    return path


# (name, extra arguments built from tmp_path, what the error line must contain)
CASES = [
    ("unknown trainer key", lambda t: ["--trainer.max_epocs", "3"], "unrecognized arguments: --trainer.max_epocs 3"),
    ("unknown model key", lambda t: ["--model.init_args.hiden", "8"], "Option 'hiden' is not accepted"),
    ("unknown key in a file", lambda t: ["--config", str(write(t / "typo.yaml", "model:\n  init_args:\n    betta: 3\n"))],
     "Option 'betta' is not accepted"),
    ("wrong type", lambda t: ["--trainer.max_epochs", "ten"], 'Parser key "trainer.max_epochs": Expected a <class \'int\'>'),
    ("wrong type in data", lambda t: ["--data.init_args.batch_size", "many"], 'Parser key "batch_size"'),
    ("bad choice", lambda t: ["--dataset.validation", "sometimes"], 'Parser key "dataset.validation"'),
    ("missing data root", lambda t: ["--dataset.root", str(t / "nowhere")], "dataset.root {t}/nowhere: no such folder"),
    ("missing config file", lambda t: ["--config", str(t / "absent.yaml")], "File does not exist: '{t}/absent.yaml'"),
    ("broken YAML", lambda t: ["--config", str(write(t / "broken.yaml", "trainer: [max_epochs: 3\n"))], "--config {t}/broken.yaml:2:1: not a plain YAML config"),
    ("missing checkpoint", lambda t: ["--ckpt_path", str(t / "absent.ckpt")], "ckpt_path {t}/absent.ckpt: no such file"),
    ("checkpoint is a folder", lambda t: ["--ckpt_path", str(t)], "ckpt_path {t}: no such file"),
    ("empty checkpoint", lambda t: ["--ckpt_path", str(write(t / "empty.ckpt", ""))], "empty.ckpt: not a readable torch file"),
    ("a tensor, not a checkpoint", lambda t: ["--ckpt_path", str(t / "tensor.ckpt")], "tensor.ckpt: not a Lightning checkpoint"),
    ("a stageless checkpoint", lambda t: ["--ckpt_path", str(t / "plain.ckpt")],
     "plain.ckpt: a checkpoint of no vipr stage, expected one of the rpr stage"),
    ("fraction out of range", lambda t: ["--dataset.holdout_fraction", "1.5"],
     "dataset.holdout_fraction: 1.5 is out of range; expected a finite number in [0, 1)"),
    ("negative batch size", lambda t: ["--data.batch_size", "-1"],
     "data.batch_size: -1 is out of range; expected an integer in [1, 1048576]"),
    ("negative epochs", lambda t: ["--trainer.max_epochs", "-3"],
     "trainer.max_epochs: -3 is out of range; expected an integer ≥ -1"),
    ("zero image size", lambda t: ["--dataset.short_side", "0"],
     "dataset.short_side: 0 is out of range; expected an integer in [1, 16384]"),
    ("crop larger than the image", lambda t: ["--dataset.short_side", "32", "--dataset.crop", "40"],
     "dataset.crop: 40 is larger than the image it is cut from (dataset.short_side 32)"),
    ("infinite learning rate", lambda t: ["--model.learning_rate", "inf"], 'Parser key "learning_rate"'),
    ("negative loss weight", lambda t: ["--model.beta", "-2"], "model.beta: -2.0 is out of range"),
    ("seed out of range", lambda t: ["--seed_everything", "-1"], "seed_everything: -1 is out of range"),
    ("a combination Lightning refuses", lambda t: ["--trainer.val_check_interval", "1000"],
     "trainer: `val_check_interval` (1000) must be less than or equal to the number of the training batches"),
]


@pytest.mark.parametrize("name,extra,expected", CASES, ids=[case[0] for case in CASES])
def test_bad_input_is_one_line_naming_it(tmp_path, capsys, synthetic_root, name, extra, expected):
    torch.save(torch.zeros(3), tmp_path / "tensor.ckpt")
    torch.save({"state_dict": {}}, tmp_path / "plain.ckpt")
    root = [] if "dataset.root" in expected else ["--dataset.root", str(synthetic_root)]
    code = main(rpr(tmp_path, *root, "--dataset.cache_dir", str(tmp_path / "cache"), *extra(tmp_path)))
    error = capsys.readouterr().err
    last = error.strip().splitlines()[-1]
    assert code == 2, error[-2000:]
    assert last.startswith("vipr: error: ") and expected.format(t=tmp_path) in last, last
    assert "Traceback" not in error and len(last) < 400


def test_the_console_script_prints_no_traceback(tmp_path):
    config = tiny_config(tmp_path / "tiny.yaml", tmp_path / "run")
    result = subprocess.run([sys.executable, "-m", "vipr", "fit", "--config", str(config), "--trainer.max_steps", "x",
                             "--ckpt_path", str(tmp_path / "absent.ckpt")],
                            capture_output=True, text=True, env=subprocess_env(), timeout=120)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vipr: error: Parser key \"trainer.max_steps\": Expected a <class 'int'>")
