"""A full disk at each kind of write (a small tmpfs, filled): one `vipr: error:` line naming the path
and "no space left", nothing damaged or half-written, and the same command finishes once space is freed.

Mounting a tmpfs needs root (as CI runs); elsewhere these tests are skipped with that reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from reliability_helpers import CONFIGS
from test_fetch import no_proxy_for_loopback, server, seven_scenes_zip  # noqa: F401 - the loopback server fixtures

from vipr.core.files import TEMP_PREFIX
from vipr.orchestration.cli import main


@pytest.fixture
def disk(tmp_path):
    """A 24 MB tmpfs at tmp_path/disk (unmounted afterwards)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(mount)],
                                           capture_output=True).returncode != 0:
        pytest.skip("mounting a tmpfs needs root (mount -t tmpfs); the full-disk tests did not run")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(disk: Path, leave: int = 0) -> Path:
    """A filler file that leaves ``leave`` bytes free on ``disk``."""
    filler = disk / "filler"
    free = shutil.disk_usage(disk).free
    with open(filler, "wb") as handle:
        block = b"\0" * (1 << 20)
        remaining = max(free - leave, 0)
        try:
            while remaining > 0:
                remaining -= handle.write(block[:min(len(block), remaining)])
            handle.flush()
            os.fsync(handle.fileno())
        except OSError:
            pass  # full already
    return filler


def full_disk_error(capsys, code: int, path: Path) -> str:
    error = capsys.readouterr().err
    assert code == 2, error[-3000:]
    line = error.strip().splitlines()[-1]
    assert line.startswith("vipr: error: ") and str(path) in line and "no space left" in line.lower(), line
    assert "Traceback" not in error
    return line


def no_temp_files(folder: Path) -> None:
    assert not list(folder.rglob(TEMP_PREFIX + "*")), list(folder.rglob(TEMP_PREFIX + "*"))


def rpr_fit(run, root, cache, *extra):
    return main(["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--dataset.root", str(root),
                 "--dataset.cache_dir", str(cache), "--dataset.num_workers", "0", "--trainer.logger", "false",
                 "--trainer.enable_progress_bar", "false", "--trainer.default_root_dir", str(run), *extra])


@pytest.mark.parametrize("write", ["epoch end", "periodic"])
def test_checkpoint_on_a_full_disk(disk, synthetic_root, tmp_path, capsys, write):
    run, cache = disk / "run", tmp_path / "cache"
    assert rpr_fit(run, synthetic_root, cache, "--trainer.max_epochs", "1") == 0
    last = run / "checkpoints" / "last.ckpt"
    steps = torch.load(last, weights_only=True)["global_step"]
    filler = fill(disk, leave=1 << 20)  # less than one checkpoint
    # The periodic write: after the first step of the resumed epoch, its interval long past.
    interval = ["--checkpoint.interval_minutes", "1e-6"] if write == "periodic" else []
    resume = ["--trainer.max_epochs", "2", "--ckpt_path", "last", *interval]
    full_disk_error(capsys, rpr_fit(run, synthetic_root, cache, *resume), last)
    assert torch.load(last, weights_only=True)["global_step"] == steps  # the previous one is whole
    no_temp_files(run)
    filler.unlink()
    assert rpr_fit(run, synthetic_root, cache, *resume) == 0
    assert torch.load(last, weights_only=True)["global_step"] == 2 * steps


def test_flow_cache_on_a_full_disk(disk, synthetic_root, tmp_path, capsys):
    cache = disk / "cache"
    args = ["cache-flow", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--dataset.root", str(synthetic_root),
            "--dataset.cache_dir", str(cache), "--trainer.default_root_dir", str(tmp_path / "run")]
    filler = fill(disk, leave=64 << 10)
    full_disk_error(capsys, main(args), cache)
    no_temp_files(cache)
    for entry in cache.rglob("*.npy"):
        np.load(entry, allow_pickle=False)  # each entry is whole, or absent
    filler.unlink()
    assert main(args) == 0
    assert main(args) == 0 and " 0 computed" in capsys.readouterr().out


def test_frame_cache_on_a_full_disk(disk, synthetic_root, tmp_path, capsys):
    cache = disk / "cache"
    args = ["fit", "--config", str(CONFIGS / "apr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(synthetic_root), "--dataset.cache_dir", str(cache), "--trainer.logger", "false",
            "--trainer.max_steps", "1", "--trainer.default_root_dir", str(tmp_path / "run")]
    filler = fill(disk, leave=96 << 10)  # some frames fit, not all
    full_disk_error(capsys, main(args), cache)
    no_temp_files(cache)
    for shard in (cache / "frames").rglob("*.npy"):
        np.load(shard, mmap_mode="r", allow_pickle=False)
    filler.unlink()
    assert main(args) == 0


def test_pe_caches_on_a_full_disk(disk, pipeline_run, synthetic_root, tmp_path, capsys):
    _, runs = pipeline_run
    (apr,) = runs.rglob("apr/checkpoints/last.ckpt")
    (rpr,) = runs.rglob("rpr/checkpoints/last.ckpt")
    cache = disk / "cache"
    args = ["fit", "--config", str(CONFIGS / "pe_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(synthetic_root), "--dataset.cache_dir", str(cache), "--dataset.holdout_fraction", "0.2",
            "--data.init_args.apr_checkpoint", str(apr), "--data.init_args.rpr_checkpoint", str(rpr),
            "--trainer.logger", "false", "--trainer.default_root_dir", str(tmp_path / "run")]
    filler = fill(disk, leave=0)
    full_disk_error(capsys, main(args), cache)
    no_temp_files(cache)
    filler.unlink()
    assert main(args) == 0


def test_test_predictions_on_a_full_disk(disk, pipeline_run, synthetic_root, capsys):
    _, runs = pipeline_run
    (rpr,) = runs.rglob("rpr/checkpoints/last.ckpt")
    run = disk / "rpr"
    args = ["test", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
            "--dataset.root", str(synthetic_root), "--ckpt_path", str(rpr), "--trainer.logger", "false",
            "--trainer.default_root_dir", str(run)]
    (run / "predictions").mkdir(parents=True)
    filler = fill(disk, leave=0)
    full_disk_error(capsys, main(args), run)
    no_temp_files(run)
    filler.unlink()
    assert main(args) == 0 and (run / "predictions" / "test.csv").is_file() and (run / "metrics.json").is_file()


def test_report_on_a_full_disk(disk, pipeline_run, capsys):
    _, runs = pipeline_run
    out = disk / "report"
    args = ["report", str(runs), "--out", str(out)]
    filler = fill(disk, leave=16 << 10)
    full_disk_error(capsys, main(args), out)
    no_temp_files(out)
    filler.unlink()
    assert main(args) == 0 and (out / "report.json").is_file()


def test_vipr_predict_output_on_a_full_disk(disk, pipeline_run, synthetic_root, capsys):
    _, runs = pipeline_run
    (pe_checkpoint,) = runs.rglob("pe_online/checkpoints/last.ckpt")
    images = next(path for path in sorted(synthetic_root.rglob("seq-*")) if path.is_dir())
    out, covariance = disk / "poses.csv", disk / "poses_covariance.csv"
    args = ["predict", "--pe_checkpoint", str(pe_checkpoint), "--images", str(images), "--out", str(out)]
    # Two pages: the poses fit, their covariances (a longer line each) run out of room mid-run.
    (disk / "room").write_bytes(b"\0" * 8192)
    filler = fill(disk, leave=0)
    (disk / "room").unlink()
    full_disk_error(capsys, main(args), covariance)
    for path in (out, covariance):
        lines = path.read_text().splitlines()
        assert len(lines) > 2 and all(line.count(",") == lines[0].count(",") for line in lines), path
    written = len(covariance.read_text().splitlines())
    filler.unlink()
    assert main(args) == 0 and len(covariance.read_text().splitlines()) > written


def test_vipr_fetch_on_a_full_disk(disk, server, tmp_path, capsys):
    # 64 KB that do not compress: half of the archive fits.
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess",
                                                 extra=[("chess/notes.bin", np.random.default_rng(0).bytes(1 << 16))])
    out = disk / "data"
    args = ["fetch", "7scenes", "--out", str(out), "--scenes", "[chess]", "--mirror", server.url]
    filler = fill(disk, leave=32 << 10)
    line = full_disk_error(capsys, main(args), out / ".downloads")
    assert ".part" in line
    filler.unlink()
    assert main(args) == 0 and (out / "chess" / "seq-01").is_dir()
    assert server.requests[-1][1] is not None, server.requests  # the rerun continued the .part (a Range request)


def test_vipr_fetch_unpack_on_a_full_disk(disk, server, tmp_path, capsys):
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess",
                                                 extra=[("chess/notes.bin", np.random.default_rng(1).bytes(1 << 16))])
    out = disk / "data"
    args = ["fetch", "7scenes", "--out", str(out), "--scenes", "[chess]", "--mirror", server.url]
    filler = fill(disk, leave=len(server.files["chess.zip"]) + (16 << 10))  # the download fits, its contents not
    full_disk_error(capsys, main(args), out / "chess")
    assert not (out / "chess").exists() and not list(out.glob(".unpacking-*"))
    assert (out / ".downloads" / "chess.zip").is_file()  # kept for the rerun
    filler.unlink()
    assert main(args) == 0 and (out / "chess" / "seq-01").is_dir()
    assert len(server.requests) == 1  # the rerun unpacked the archive it had


def test_vipr_predict_bag_output_on_a_full_disk(disk, pipeline_run, synthetic_root, tmp_path, capsys):
    """A ROS 2 bag output (.mcap) that runs out of room mid-run keeps the poses so far in a readable bag."""
    from rosbags.highlevel import AnyReader

    from vipr.core.mcap_writer import typestore

    _, runs = pipeline_run
    (pe_checkpoint,) = runs.rglob("pe_online/checkpoints/last.ckpt")
    images = next(path for path in sorted(synthetic_root.rglob("seq-*")) if path.is_dir())
    out = disk / "poses.mcap"
    args = ["predict", "--pe_checkpoint", str(pe_checkpoint), "--images", str(images), "--out", str(out),
            "--covariance", str(tmp_path / "covariance.csv")]
    (disk / "room").write_bytes(b"\0" * 8192)
    filler = fill(disk, leave=0)
    (disk / "room").unlink()
    full_disk_error(capsys, main(args), out)

    def poses():
        with AnyReader([out], default_typestore=typestore()) as reader:
            return [time for connection, time, _ in reader.messages() if connection.topic == "/vipr/pose"]

    written = poses()
    assert len(written) > 2
    filler.unlink()
    assert main(args) == 0 and len(poses()) > len(written)
