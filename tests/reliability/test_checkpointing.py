"""AtomicCheckpointIO: where and how it writes, the kept previous checkpoint, refusals."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from lightning.pytorch.trainer.connectors.checkpoint_connector import _CheckpointConnector

from vipr.core.errors import NonFiniteError
from vipr.orchestration.checkpoint_io import TEMP_STEM, AtomicCheckpointIO, backup_path, clean_temp_files
from vipr.core.errors import ConfigError


def checkpoint(value: float) -> dict:
    return {"state_dict": {"weight": torch.full((4,), value)}, "global_step": int(value)}


def test_writes_a_fsynced_temp_file_in_the_folder_then_replaces(tmp_path, monkeypatch):
    events = []
    real_replace, real_fsync = os.replace, os.fsync
    monkeypatch.setattr(os, "replace", lambda src, dst: (events.append(("replace", Path(src), Path(dst))),
                                                          real_replace(src, dst))[1])
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("fsync",)), real_fsync(fd))[1])
    path = tmp_path / "checkpoints" / "last.ckpt"
    AtomicCheckpointIO().save_checkpoint(checkpoint(1.0), path)
    assert events[0] == ("fsync",)  # the data is on disk before it is published
    _, source, target = events[1]
    assert target == path and source.parent == path.parent and source.name.startswith(TEMP_STEM)
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.ckpt"]
    assert torch.load(path, weights_only=True)["global_step"] == 1


def test_keeps_the_previous_checkpoint_and_falls_back_to_it(tmp_path, caplog):
    io = AtomicCheckpointIO()
    path = tmp_path / "last.ckpt"
    io.save_checkpoint(checkpoint(1.0), path)
    io.save_checkpoint(checkpoint(2.0), path)
    assert io.load_checkpoint(path)["global_step"] == 2
    assert torch.load(backup_path(path), weights_only=True)["global_step"] == 1
    path.write_bytes(path.read_bytes()[:100])  # e.g. a copy cut short outside vipr
    with caplog.at_level("WARNING", logger="vipr.orchestration.checkpoint_io"):
        assert io.load_checkpoint(path)["global_step"] == 1
    assert "loading the previous checkpoint" in caplog.text and str(backup_path(path)) in caplog.text


def test_a_failed_write_leaves_the_published_checkpoint_and_no_temp_file(tmp_path, monkeypatch):
    io = AtomicCheckpointIO()
    path = tmp_path / "last.ckpt"
    io.save_checkpoint(checkpoint(1.0), path)
    before = path.read_bytes()

    def broken_save(obj, handle):
        handle.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        io.save_checkpoint(checkpoint(2.0), path)
    assert path.read_bytes() == before
    assert not list(tmp_path.glob(TEMP_STEM + "*"))


def test_refuses_non_finite_weights_and_keeps_the_good_file(tmp_path):
    io = AtomicCheckpointIO()
    path = tmp_path / "last.ckpt"
    io.save_checkpoint(checkpoint(1.0), path)
    bad = checkpoint(2.0)
    bad["state_dict"]["weight"][2] = float("nan")
    with pytest.raises(NonFiniteError, match=r"last\.ckpt: non-finite weights in weight"):
        io.save_checkpoint(bad, path)
    assert torch.load(path, weights_only=True)["global_step"] == 1


def test_missing_and_pickled_checkpoints_are_refused(tmp_path):
    io = AtomicCheckpointIO()
    with pytest.raises(ConfigError, match=r"ckpt_path .*nope\.ckpt: no such file"):
        io.load_checkpoint(tmp_path / "nope.ckpt")
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    torch.save({"state_dict": {}, "payload": Payload()}, tmp_path / "evil.ckpt")
    torch.save(checkpoint(1.0), backup_path(tmp_path / "evil.ckpt"))  # a pickle never falls back silently
    with pytest.raises(ConfigError, match=r"evil\.ckpt: refused, not a weights-only torch file"):
        io.load_checkpoint(tmp_path / "evil.ckpt")
    assert not marker.exists()


def test_leftovers_do_not_confuse_lightning_and_are_cleaned(tmp_path):
    # Lightning numbers SLURM checkpoints by the digits of every file name containing "ckpt_".
    io = AtomicCheckpointIO()
    io.save_checkpoint(checkpoint(1.0), tmp_path / _CheckpointConnector.hpc_save_path(tmp_path))
    leftover = tmp_path / f"{TEMP_STEM}0123456789abcdef"
    leftover.write_bytes(b"killed mid-write")
    io.save_checkpoint(checkpoint(2.0), tmp_path / "last.ckpt")
    io.save_checkpoint(checkpoint(3.0), tmp_path / "last.ckpt")
    assert _CheckpointConnector.hpc_save_path(tmp_path) == str(tmp_path / "hpc_ckpt_2.ckpt")
    assert not backup_path(tmp_path / "hpc_ckpt_1.ckpt").exists()
    assert leftover.exists()  # young: might belong to a live writer
    os.utime(leftover, (0, 0))
    assert clean_temp_files(tmp_path) == 1 and not leftover.exists()


def test_every_stage_gets_the_plugin_and_a_config_may_bring_its_own(tmp_path):
    from lightning.pytorch.plugins import TorchCheckpointIO

    from vipr.orchestration.lightning_cli import run_lightning_cli

    config = tmp_path / "c.yaml"
    config.write_text("model:\n  class_path: tiny_lightning.TinyRegressor\ndata:\n  class_path: tiny_lightning.TinyData\n"
                      f"trainer:\n  logger: false\n  default_root_dir: {tmp_path}\n")
    cli = run_lightning_cli(["--config", str(config)], run=False)
    assert isinstance(cli.trainer.strategy.checkpoint_io, AtomicCheckpointIO)
    cli = run_lightning_cli(["--config", str(config), "--trainer.plugins+=lightning.pytorch.plugins.TorchCheckpointIO"],
                            run=False)
    assert type(cli.trainer.strategy.checkpoint_io) is TorchCheckpointIO


def test_a_stage_checkpoint_is_read_once_until_it_is_written_again(tmp_path, monkeypatch):
    from vipr.stages import checkpoints

    io, path = AtomicCheckpointIO(), tmp_path / "last.ckpt"
    io.save_checkpoint({**checkpoint(1.0), checkpoints.STAGE: "rpr"}, path)
    first = checkpoints.read_stage_checkpoint(path, "rpr", key="data.rpr_checkpoint")
    reads = []
    real = checkpoints.read_checkpoint
    monkeypatch.setattr(checkpoints, "read_checkpoint", lambda *args, **kwargs: (reads.append(args), real(*args, **kwargs))[1])
    assert checkpoints.read_stage_checkpoint(path, "rpr", key="data.rpr_checkpoint") is first and reads == []
    # Written again, as a fit does (a new file put in place): read anew, and still checked.
    io.save_checkpoint({**checkpoint(2.0), checkpoints.STAGE: "rpr"}, path)
    assert checkpoints.read_stage_checkpoint(path, "rpr", key="data.rpr_checkpoint")["global_step"] == 2 and reads
    with pytest.raises(ConfigError, match="expected one of the apr stage"):
        checkpoints.read_stage_checkpoint(path, "apr", key="data.apr_checkpoint")
