"""Bad data: truncated, empty and non-image frames, a NaN pose, a non-rotation matrix and a missing frame are
all listed, each with its reason, when `vipr fit` starts (vipr.data.validation), never mid-epoch."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from datasets import known_poses, write_image, write_industry_csv, write_seven_scenes, pose_datamodule
from reliability_helpers import CONFIGS

from vipr.orchestration.cli import main
from vipr.data.validation import check_image, frame_gaps, read_validated
from vipr.core.errors import DataError


@pytest.fixture
def damaged(tmp_path):
    """Three training streams with six bad files between them, and what each one's error must say."""
    scene = write_seven_scenes(tmp_path / "data", {name: known_poses(10) for name in ("seq-01", "seq-02", "seq-03", "seq-04")},
                               ["seq-01", "seq-02", "seq-03"], ["seq-04"], image_size=32)
    frame = lambda sequence, index, kind: scene / sequence / f"frame-{index:06d}.{kind}"  # noqa: E731
    truncated = frame("seq-01", 3, "color.png")
    truncated.write_bytes(truncated.read_bytes()[:40])
    frame("seq-01", 5, "color.png").write_bytes(b"")
    frame("seq-01", 7, "color.png").write_text("this is not an image\n")
    frame("seq-02", 2, "pose.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    frame("seq-02", 4, "pose.txt").write_text("1 0 0 0\n0 2 0 0\n0 0 1 0\n0 0 0 1\n")
    for kind in ("color.png", "pose.txt", "depth.png"):
        frame("seq-03", 6, kind).unlink()
    expected = {
        truncated: "truncated (40 bytes, no end-of-image marker)",
        frame("seq-01", 5, "color.png"): "empty file (0 bytes)",
        frame("seq-01", 7, "color.png"): "not a PNG image (starts with b'this is ')",
        frame("seq-02", 2, "pose.txt"): "expected a finite number for a matrix entry, got 'nan'",
        frame("seq-02", 4, "pose.txt"): "not a rotation matrix",
        frame("seq-03", 7, "color.png"): "1 frame missing before it (frame 5 → 7, the stream's step is 1)",
    }
    return tmp_path / "data", expected


def test_every_bad_file_is_listed_with_its_reason(damaged):
    root, expected = damaged
    with pytest.raises(DataError) as caught:
        pose_datamodule(str(root), short_side=32, crop=32, num_workers=0).setup("fit")
    lines = str(caught.value).splitlines()
    assert lines[0] == (f"dataset.root {root}: 6 problems in the train split (fix or remove these files; "
                        "--dataset.validate off skips this check):")
    for path, reason in expected.items():
        assert any(line.startswith(f"  {path}") and reason in line for line in lines[1:]), (path, lines)
    assert len(lines) == 1 + len(expected)


def test_vipr_fit_stops_at_start_up_with_the_list(damaged, tmp_path, capsys):
    root, expected = damaged
    code = main(["fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--config", str(CONFIGS / "overlays" / "debug.yaml"),
                 "--dataset.root", str(root), "--trainer.logger", "false", "--trainer.default_root_dir", str(tmp_path / "run")])
    error = capsys.readouterr().err
    assert code == 2 and "vipr: error: dataset.root" in error and "Traceback" not in error
    assert all(str(path) in error for path in expected)
    assert not (tmp_path / "run" / "checkpoints").exists()  # stopped before any training


def test_a_clean_split_passes_without_decoding_and_decode_mode_catches_more(tmp_path, monkeypatch):
    root = write_industry_csv(tmp_path / "csv", {"drive": {"cam0": known_poses(8)}}, image_size=16)
    decoded = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a: (decoded.append(1), real(*a))[1])
    sequences = read_validated(root, "csv", "train")
    assert len(sequences) == 1 and decoded == []
    # A whole-looking PNG (signature, end marker) with garbage inside: only decoding sees it.
    image = sequences[0].images[2]
    data = bytearray(image.read_bytes())
    data[8:-12] = bytes(len(data) - 20)
    image.write_bytes(bytes(data))
    assert read_validated(root, "csv", "train", mode="quick")
    with pytest.raises(DataError, match=f"{image}: not a decodable image"):
        read_validated(root, "csv", "train", mode="decode")
    with pytest.raises(DataError, match="dataset.validate must be one of quick, decode, off"):
        read_validated(root, "csv", "train", mode="always")


def test_image_and_gap_checks(tmp_path):
    png, jpeg = write_image(tmp_path / "a.png"), write_image(tmp_path / "b.jpg")
    assert check_image(png) is None and check_image(jpeg) is None and check_image(png, decode=True) is None
    jpeg.write_bytes(jpeg.read_bytes()[:-100])
    assert check_image(jpeg).startswith("truncated")
    assert check_image(tmp_path / "absent.png") == "missing"
    (tmp_path / "c.jpg").write_bytes(np.arange(100, dtype=np.uint8).tobytes())
    assert check_image(tmp_path / "c.jpg").startswith("not a JPG image")
    every_other = [tmp_path / f"frame{n:05d}.png" for n in (0, 2, 4, 6, 10, 12)]
    assert frame_gaps(every_other) == [f"{every_other[4]}: 1 frame missing before it (frame 6 → 10, the stream's step "
                                       "is 2); a window would span the gap"]
    assert frame_gaps([tmp_path / "left.png", tmp_path / "right.png"]) == []  # names without numbers


def test_images_that_passed_are_only_stat_ed_next_time(tmp_path, monkeypatch):
    import builtins

    root = write_industry_csv(tmp_path / "csv", {"drive": {"cam0": known_poses(6)}}, image_size=16)
    cache = tmp_path / "cache"
    sequences = read_validated(root, "csv", "train", cache_dir=cache)
    images = {str(path) for path in sequences[0].images}
    opened = []
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda file, *a, **k: (opened.append(str(file)), real_open(file, *a, **k))[1])
    read_validated(root, "csv", "train", cache_dir=cache)
    assert not images & set(opened)
    # A file changed since (even with its old size and mtime put back) is checked again.
    image = sequences[0].images[3]
    stat = image.stat()
    image.write_bytes(b"\x00" * stat.st_size)
    import os

    os.utime(image, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    with pytest.raises(DataError, match=f"{image}: not a PNG image"):
        read_validated(root, "csv", "train", cache_dir=cache)
