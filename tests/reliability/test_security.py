"""Security: weights-only loading everywhere, pickled checkpoints and YAML python tags refused (nothing
they carry runs), caches hold no pickles."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from reliability_helpers import tiny_config

from vipr.orchestration.cli import main
from vipr.core.errors import ConfigError
from vipr.stages.checkpoints import load_stage
from vipr.stages.apr import APRModule
from vipr.stages.rpr import RPRModule

from datasets import pose_datamodule

REPOSITORY = Path(__file__).parents[2]
SOURCES = sorted([*(REPOSITORY / "src").rglob("*.py"), *(REPOSITORY / "callbacks").rglob("*.py")])


def calls(tree: ast.AST, module: str, function: str):
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == function
                and isinstance(node.func.value, ast.Name) and node.func.value.id == module):
            yield node


def keyword(node: ast.Call, name: str):
    return next((k.value.value for k in node.keywords if k.arg == name and isinstance(k.value, ast.Constant)), None)


def test_every_load_in_the_sources_is_weights_only_and_pickle_free():
    assert len(SOURCES) > 50
    problems = []
    for path in SOURCES:
        text = path.read_text()
        tree = ast.parse(text)
        where = path.relative_to(REPOSITORY)
        problems += [f"{where}:{n.lineno}: torch.load without weights_only=True" for n in calls(tree, "torch", "load")
                     if keyword(n, "weights_only") is not True]
        problems += [f"{where}:{n.lineno}: np.load without allow_pickle=False" for n in calls(tree, "np", "load")
                     if keyword(n, "allow_pickle") is not False]
        problems += [f"{where}:{n.lineno}: {m}.{f}" for m, f in (("pickle", "load"), ("pickle", "loads"), ("yaml", "load"),
                                                                 ("yaml", "unsafe_load"), ("yaml", "full_load"))
                     for n in calls(tree, m, f)]
        problems += [f"{where}: weights_only=False" for line in text.splitlines() if "weights_only=False" in line]
    assert problems == []


def pickled_checkpoint(path: Path, marker: Path) -> Path:
    class Payload:
        def __reduce__(self):
            return (Path.write_text, (marker, "pwned"))

    torch.save({"state_dict": {}, "vipr_stage": "tiny", "epoch": Payload()}, path)
    return path


@pytest.mark.parametrize("command", ["fit", "test"])
def test_a_pickled_ckpt_path_is_refused_and_runs_nothing(tmp_path, capsys, command):
    marker = tmp_path / "marker"
    evil = pickled_checkpoint(tmp_path / "evil.ckpt", marker)
    config = tiny_config(tmp_path / "tiny.yaml", tmp_path / "run")
    assert main([command, "--config", str(config), "--ckpt_path", str(evil)]) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith(f"vipr: error: ckpt_path {evil}: refused, not a weights-only torch file")
    assert not marker.exists()


def test_load_stage_refuses_pickles_and_other_stages(tmp_path):
    marker = tmp_path / "marker"
    evil = pickled_checkpoint(tmp_path / "evil.ckpt", marker)
    with pytest.raises(ConfigError, match=r"model\.rpr_checkpoint .*evil\.ckpt: refused"):
        load_stage(evil, RPRModule, key="model.rpr_checkpoint")
    assert not marker.exists()
    module = RPRModule(hidden=8, fc_hidden=4)
    path = tmp_path / "rpr.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams), "vipr_stage": "rpr"}, path)
    assert isinstance(load_stage(path, RPRModule, key="checkpoint"), RPRModule)
    with pytest.raises(ConfigError, match=r"rpr\.ckpt: a checkpoint of the rpr stage, expected one of the apr stage"):
        load_stage(path, APRModule, key="checkpoint")


@pytest.mark.parametrize("tagged", [
    "trainer: !!python/object/apply:os.system ['touch {marker}']\n",
    "model:\n  init_args:\n    width: !!python/object/apply:pathlib.Path.touch [!!python/object/apply:pathlib.Path ['{marker}']]\n",
    "data: !!python/name:os.system\n",
])
def test_yaml_python_tags_are_refused(tmp_path, capsys, tagged):
    marker = tmp_path / "marker"
    config = tiny_config(tmp_path / "tiny.yaml", tmp_path / "run")
    evil = tmp_path / "evil.yaml"
    evil.write_text(tagged.format(marker=marker))
    assert main(["fit", "--config", str(config), "--config", str(evil)]) == 2
    error = capsys.readouterr().err
    last = error.strip().splitlines()[-1]
    assert last.startswith(f"vipr: error: --config {evil}:") and "python tags are refused" in last
    assert "Traceback" not in error
    assert not marker.exists()


def test_caches_hold_no_pickles(synthetic_root, tmp_path):
    """Statistics, the image index and the flow cache (zones and flow fields): JSON and .npy only."""
    from vipr.flow.settings import FlowSettings

    cache = tmp_path / "cache"
    apr = pose_datamodule(str(synthetic_root), short_side=48, crop=32, num_workers=0, cache_dir=str(cache))
    apr.setup("fit")
    rpr = pose_datamodule(str(synthetic_root), image_frames=[], short_side=None, crop=32, batch_size=16,
                         num_workers=0, cache_dir=str(cache), flow=FlowSettings(backend="dis", store_flow=True))
    rpr.setup("fit")
    next(iter(rpr.train_dataloader()))
    rpr.flow_cache.flush()
    counts = {".npy": 0, ".json": 0}
    for path in cache.rglob("*"):
        if not path.is_file():
            continue
        head = path.read_bytes()[:6]
        if path.suffix == ".npy":
            assert head == b"\x93NUMPY", path
            assert np.load(path, allow_pickle=False).dtype != object
        elif path.suffix == ".json":
            json.loads(path.read_text())
        else:
            raise AssertionError(f"{path}: unexpected file in the cache")
        counts[path.suffix] += 1
    assert counts[".npy"] >= 2 * 16 * 3 / 2 and counts[".json"] >= 3
