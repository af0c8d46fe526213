"""The TUM reader (vipr.data.tum): trajectory files beside image folders named by timestamp.

Datasets are written here from known camera-to-world poses (tests/datasets.py), as a TUM
exporter writes them: ``timestamp tx ty tz qx qy qz qw``, quaternion w last, so that a reader
that keeps the file's order, or matches an image to the wrong pose, gives back other poses.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from datasets import known_poses, pose_datamodule, quaternion_of, write_image
from helpers import data_error

from vipr.core.errors import DataError
from vipr.core.geometry import quaternion_to_matrix
from vipr.data import FORMATS, read_sequences
from vipr.data.tum import image_timestamp, read_tum
from vipr.data.validation import read_validated

# A TUM RGB-D recording's first timestamp, so that times have the magnitude real files have.
T0 = 1305031102.175304


def tum_line(time: str, matrix: np.ndarray, flip: bool = False) -> str:
    """One TUM line for a camera-to-world ``matrix``: ``time tx ty tz qx qy qz qw``.

    ``flip`` writes -q (the same rotation), as exporters that do not fix the hemisphere do.
    """
    w, x, y, z = quaternion_of(matrix) * (-1.0 if flip else 1.0)
    values = [*matrix[:3, 3], x, y, z, w]
    return time + " " + " ".join(repr(float(value)) for value in values)


def write_sequence(folder: Path, pose_times: list[str], matrices: list[np.ndarray], image_names: list[str]) -> Path:
    """``folder/groundtruth.txt`` (a comment header as TUM RGB-D has, every other quaternion
    negated) and ``folder/rgb/<name>`` for each image name; returns ``folder``."""
    lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    lines += [tum_line(time, matrix, flip=index % 2 == 1)
              for index, (time, matrix) in enumerate(zip(pose_times, matrices))]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    for name in image_names:
        write_image(folder / "rgb" / name)
    return folder


def seconds(time: float) -> str:
    """A TUM-style timestamp text (microseconds, as TUM RGB-D writes them)."""
    return f"{time:.6f}"


def simple_sequence(folder: Path, count: int = 6, offset: float = 0.0) -> list[np.ndarray]:
    """``count`` frames at 30 Hz whose image names equal the pose timestamps; returns the poses."""
    poses = known_poses(count, offset)
    times = [seconds(T0 + index / 30) for index in range(count)]
    write_sequence(folder, times, poses, [f"{time}.png" for time in times])
    return poses


def assert_poses(sequence, matrices: list[np.ndarray]) -> None:
    """Positions and rotations of ``sequence`` equal ``matrices``; quaternions (w, x, y, z), w >= 0."""
    expected = torch.tensor(np.stack(matrices), dtype=torch.float64)
    torch.testing.assert_close(sequence.positions, expected[:, :3, 3], atol=1e-9, rtol=0)
    torch.testing.assert_close(quaternion_to_matrix(sequence.quaternions), expected[:, :3, :3], atol=1e-9, rtol=0)
    torch.testing.assert_close(sequence.quaternions,
                               torch.tensor(np.stack([quaternion_of(m) for m in matrices])), atol=1e-9, rtol=0)
    assert bool((sequence.quaternions[:, 0] >= 0).all())


# --- poses and matching ------------------------------------------------------------------------


def test_tum_poses_in_our_convention(tmp_path):
    poses = simple_sequence(tmp_path / "run1")

    (sequence,) = read_tum(tmp_path, "train")
    assert sequence.name == f"{tmp_path.name}/run1"
    assert (sequence.scene, sequence.camera) == (tmp_path.name, "cam0")
    assert sequence.images == tuple(tmp_path / "run1/rgb" / f"{seconds(T0 + i / 30)}.png" for i in range(6))
    # qx qy qz qw in the file, (w, x, y, z) with w >= 0 in the record, also for the negated lines.
    assert_poses(sequence, poses)
    torch.testing.assert_close(sequence.timestamps, torch.tensor([T0 + i / 30 for i in range(6)], dtype=torch.float64),
                               atol=1e-6, rtol=0)
    assert sequence.intrinsics is None


def test_an_xyzw_misread_would_be_caught(tmp_path):
    # The file's first quaternion as (w, x, y, z) read in file order would differ from ours.
    poses = simple_sequence(tmp_path / "run1")
    (sequence,) = read_tum(tmp_path, "train")
    w, x, y, z = quaternion_of(poses[0])
    assert not np.allclose([x, y, z, w], [w, x, y, z])
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([w, x, y, z], dtype=torch.float64))


def test_nearest_pose_within_tolerance_with_jitter(tmp_path):
    # Motion capture at 100 Hz, a camera at 30 Hz whose timestamps jitter by a few milliseconds.
    poses = known_poses(40)
    pose_times = [seconds(T0 + index / 100) for index in range(40)]
    jitter = [0.002, -0.003, 0.001, 0.0, -0.002, 0.003, -0.001, 0.002, -0.004, 0.001, 0.0, 0.002]
    image_times = [T0 + 0.02 + index / 30 + jitter[index] for index in range(12)]
    write_sequence(tmp_path / "run1", pose_times, poses, [f"{seconds(time)}.png" for time in image_times])

    (sequence,) = read_tum(tmp_path, "train")
    def nearest(times: list[float]) -> list[int]:
        return [int(np.argmin([abs(float(p) - t) for p in pose_times])) for t in times]

    assert_poses(sequence, [poses[index] for index in nearest(image_times)])
    # The jitter moves some images to another pose than their nominal time would take.
    assert nearest(image_times) != nearest([T0 + 0.02 + index / 30 for index in range(12)])
    torch.testing.assert_close(sequence.timestamps, torch.tensor(image_times, dtype=torch.float64), atol=1e-6, rtol=0)


def test_nanosecond_image_names(tmp_path):
    start = 1403636579763555584  # EuRoC MH_01's first camera timestamp
    poses = known_poses(5)
    pose_ns = [start + index * 50_000_000 for index in range(5)]
    image_ns = [stamp + 1_000_000 for stamp in pose_ns]  # 1 ms after each pose
    write_sequence(tmp_path / "mh01", [f"{stamp // 10**9}.{stamp % 10**9:09d}" for stamp in pose_ns], poses,
                   [f"{stamp}.png" for stamp in image_ns])

    (sequence,) = read_tum(tmp_path, "train")
    assert sequence.images == tuple(tmp_path / "mh01/rgb" / f"{stamp}.png" for stamp in image_ns)
    assert_poses(sequence, poses)
    torch.testing.assert_close(sequence.timestamps, torch.tensor([s / 1e9 for s in image_ns], dtype=torch.float64),
                               atol=1e-6, rtol=0)
    assert image_timestamp("1403636579763555584.png") == 1403636579763555584
    assert image_timestamp("1305031102.175304.png") == 1305031102175304000
    assert image_timestamp("frame-000001.png") is None


def test_images_outside_the_trajectory_are_left_out(tmp_path, caplog):
    poses = known_poses(5)
    pose_times = [T0 + index / 10 for index in range(5)]
    image_times = [T0 - 0.2, T0 - 0.1] + pose_times + [T0 + 0.5, T0 + 0.6]
    write_sequence(tmp_path / "run1", [seconds(t) for t in pose_times], poses,
                   [f"{seconds(t)}.png" for t in image_times])

    with caplog.at_level(logging.INFO, logger="vipr.data.tum"):
        (sequence,) = read_tum(tmp_path, "train")
    assert sequence.images == tuple(tmp_path / "run1/rgb" / f"{seconds(t)}.png" for t in pose_times)
    assert_poses(sequence, poses)
    assert "left out 2 image(s) before the first pose and 2 after the last" in caplog.text


def test_tolerance_exceeded_in_the_middle_names_the_image_and_the_distance(tmp_path):
    # Poses every 100 ms; two images fall 40 ms from the nearest pose, inside the trajectory.
    poses = known_poses(6)
    pose_times = [seconds(T0 + index / 10) for index in range(6)]
    image_times = [T0, T0 + 0.1, T0 + 0.14, T0 + 0.2, T0 + 0.36, T0 + 0.4, T0 + 0.5]
    folder = write_sequence(tmp_path / "run1", pose_times, poses, [f"{seconds(t)}.png" for t in image_times])

    message = data_error(
        lambda: read_tum(tmp_path, "train"),
        f"{folder / 'rgb' / seconds(T0 + 0.14)}.png: no pose within 0.02 s", str(folder / "groundtruth.txt"),
        "the nearest (line 4) is 0.040 s away", f"{folder / 'rgb' / seconds(T0 + 0.36)}.png: no pose",
        "the nearest (line 7) is 0.040 s away",
        str(tmp_path / "tum.yaml"),
    )
    assert len(message.splitlines()) == 2

    # A wider tolerance, stated beside the data, accepts them.
    (tmp_path / "tum.yaml").write_text("# camera and motion capture are not synchronised\ntolerance_s: 0.06\n")
    (sequence,) = read_tum(tmp_path, "train")
    assert len(sequence) == 7
    torch.testing.assert_close(sequence.positions[2], torch.tensor(poses[1][:3, 3]))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("tolerance: 0.05\n", "unknown key tolerance"),
        ("tolerance_s: -0.01\n", "tolerance_s must be a number of seconds >= 0"),
        ("tolerance_s: 20ms\n", "'20ms'"),
        ("- 0.02\n", "expected a mapping"),
        ("tolerance_s: [0.02\n", "not valid YAML"),
    ],
)
def test_bad_settings_file(tmp_path, text, expected):
    simple_sequence(tmp_path / "run1")
    (tmp_path / "tum.yaml").write_text(text)
    data_error(lambda: read_tum(tmp_path, "train"), str(tmp_path / "tum.yaml"), expected)


def test_zero_tolerance_matches_exact_timestamps_only(tmp_path):
    poses = simple_sequence(tmp_path / "run1")
    (tmp_path / "tum.yaml").write_text("tolerance_s: 0\n")
    (sequence,) = read_tum(tmp_path, "train")
    assert_poses(sequence, poses)  # names and trajectory give the same nanoseconds, no rounding
    write_image(tmp_path / "run1/rgb" / f"{seconds(T0 + 0.05)}.png")
    data_error(lambda: read_tum(tmp_path, "train"), f"{seconds(T0 + 0.05)}.png: no pose within 0 s")


# --- errors ------------------------------------------------------------------------------------


def test_every_bad_line_is_in_one_error(tmp_path):
    simple_sequence(tmp_path / "run1", count=8)
    path = tmp_path / "run1/groundtruth.txt"
    lines = path.read_text().splitlines()  # two comment lines, then one pose a line
    lines[3] = "1305031102.2 1 2 3 0 0 0"
    lines[4] = "1305031102.3 1 two 3 0 0 0 1"
    lines[5] = "1305031102.4 1 2 3 0 0 0 0.9"
    lines[6] = "1305031102.5,1,2,3,0,0,0,1"
    lines[7] = lines[2]
    lines[8] = "nan 1 2 3 0 0 0 1"
    path.write_text("\n".join(lines) + "\n")

    message = data_error(
        lambda: read_tum(tmp_path, "train"),
        f"{path}:4: expected 8 values 'timestamp tx ty tz qx qy qz qw', got 7",
        f"{path}:5: expected a number for ty, got 'two'",
        f"{path}:6: expected a unit quaternion",
        f"{path}:7:", "not commas",
        f"{path}:8: timestamp {seconds(T0)} appears a second time (first on line 3)",
        f"{path}:9: expected a finite number for timestamp",
    )
    assert len(message.splitlines()) == 6


def test_bad_image_names_are_listed_together(tmp_path):
    simple_sequence(tmp_path / "run1")
    rgb = tmp_path / "run1/rgb"
    (rgb / "notes.txt").write_text("not an image, ignored")
    write_image(rgb / "frame-000001.png")
    write_image(rgb / f"{seconds(T0)}.jpg")
    message = data_error(lambda: read_tum(tmp_path, "train"), f"{rgb / 'frame-000001.png'}: expected an image named",
                         f"{rgb / seconds(T0)}.png: same timestamp as {rgb / seconds(T0)}.jpg")
    assert len(message.splitlines()) == 2


def test_missing_and_empty_files(tmp_path):
    simple_sequence(tmp_path / "run1")
    path = tmp_path / "run1/groundtruth.txt"
    path.write_text("# only a header\n")
    data_error(lambda: read_tum(tmp_path, "train"), f"{path}: no poses")
    simple_sequence(tmp_path / "run1")
    for image in (tmp_path / "run1/rgb").iterdir():
        image.unlink()
    data_error(lambda: read_tum(tmp_path, "train"), f"{tmp_path / 'run1/rgb'}: no images")
    (tmp_path / "run1/rgb").rmdir()
    data_error(lambda: read_tum(tmp_path, "train"), "missing image folder", str(tmp_path / "run1/rgb"))


def test_trajectory_in_nanoseconds_is_explained(tmp_path):
    # A tool that writes nanoseconds into the TUM file: no image lies within its time span.
    poses = known_poses(4)
    stamps = [1403636579763555584 + index * 50_000_000 for index in range(4)]
    write_sequence(tmp_path / "run1", [str(s) for s in stamps], poses, [f"{s}.png" for s in stamps])
    data_error(lambda: read_tum(tmp_path, "train"), "no image lies within the time span",
               "trajectory timestamps are seconds")


def test_too_few_frames(tmp_path):
    simple_sequence(tmp_path / "run1", count=3)
    data_error(lambda: read_tum(tmp_path, "train"), str(tmp_path / "run1/groundtruth.txt"), "3 frames")


# --- splits, scenes, intrinsics, registry ------------------------------------------------------


def test_split_files_select_sequences(tmp_path):
    simple_sequence(tmp_path / "run1")
    simple_sequence(tmp_path / "run2", offset=3.0)
    simple_sequence(tmp_path / "run10", offset=6.0)
    # Without split files every sequence is read, in natural order, whatever the split.
    assert [s.name for s in read_tum(tmp_path, "test")] == [f"{tmp_path.name}/run{i}" for i in (1, 2, 10)]
    (tmp_path / "TrainSplit.txt").write_text("# recordings\nrun10\nrun1\n")
    (tmp_path / "TestSplit.txt").write_text("run2\n")
    assert [s.name for s in read_tum(tmp_path, "train")] == [f"{tmp_path.name}/run10", f"{tmp_path.name}/run1"]
    assert [s.name for s in read_tum(tmp_path, "test")] == [f"{tmp_path.name}/run2"]
    (tmp_path / "TestSplit.txt").write_text("run2\nrun9\n")
    data_error(lambda: read_tum(tmp_path, "test"), f"{tmp_path / 'TestSplit.txt'}:2:", "'run9'")


def test_scenes_settings_and_intrinsics_per_dataset_folder(tmp_path):
    simple_sequence(tmp_path / "office/run1")
    simple_sequence(tmp_path / "hall/run1")
    (tmp_path / "hall/tum.yaml").write_text("tolerance_s: 0.001\n")
    write_image(tmp_path / "hall/run1/rgb" / f"{seconds(T0 + 0.1 + 0.005)}.png")
    write_image(tmp_path / "office/run1/rgb" / f"{seconds(T0 + 0.1 + 0.005)}.png")
    (tmp_path / "office/intrinsics.json").write_text('{"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5, '
                                                     '"width": 640, "height": 480}')

    (office,) = read_tum(tmp_path, "train", scenes=["office"])
    assert office.name == "office/run1" and len(office) == 7  # 5 ms off a pose: within the default 20 ms
    assert (office.intrinsics.fx, office.intrinsics.width) == (525.0, 640)
    # hall's own tum.yaml is stricter.
    data_error(lambda: read_tum(tmp_path, "train", scenes=["hall"]), "no pose within 0.001 s")
    data_error(lambda: read_tum(tmp_path, "train", scenes=["kitchen"]), "missing scene 'kitchen'")


def test_registry_reads_tum_and_validation_uses_timestamps(tmp_path):
    assert "tum" in FORMATS
    # Nanosecond names that jitter: their last digit run is no frame counter, the timestamps decide.
    start = 1403636579763555584
    image_ns = [start + index * 50_000_000 + (index % 3) * 1_000_000 for index in range(8)]
    write_sequence(tmp_path / "mh01", [f"{(s - (s % 10**6)) / 1e9:.6f}" for s in image_ns], known_poses(8),
                   [f"{s}.png" for s in image_ns])

    (sequence,) = read_sequences(str(tmp_path), "tum", "train")
    assert len(sequence) == 8
    assert read_validated(tmp_path, "tum", "train", mode="quick")[0].images == sequence.images
    # A dropped camera frame is a timestamp gap at start-up.
    (tmp_path / "mh01/rgb" / f"{image_ns[4]}.png").unlink()
    data_error(lambda: read_validated(tmp_path, "tum", "train", mode="quick"),
               f"{image_ns[5]}.png: about 1 frame(s) missing before it")


def test_datamodule_reads_tum(tmp_path):
    for name, offset in (("run1", 0.0), ("run2", 3.0)):
        simple_sequence(tmp_path / name, count=8, offset=offset)
    (tmp_path / "TrainSplit.txt").write_text("run1\n")
    (tmp_path / "TestSplit.txt").write_text("run2\n")
    datamodule = pose_datamodule(str(tmp_path), format="tum", short_side=16, crop=16, batch_size=2,
                                 num_workers=0, validation="test")
    datamodule.setup("fit")
    batch = next(iter(datamodule.train_dataloader()))
    assert batch["images"].shape[:2] == (2, 3) and batch["quaternions"].shape == (2, 4, 4)
    assert set(batch["sequence"]) == {f"{tmp_path.name}/run1"}


def test_a_reader_error_gets_no_false_gap_lines_from_timestamp_names(tmp_path):
    # With the reader failing, validation scans the image files; the fraction of a seconds name
    # is no frame counter, so only the real problem is listed.
    simple_sequence(tmp_path / "run1", count=8)
    path = tmp_path / "run1/groundtruth.txt"
    lines = path.read_text().splitlines()
    lines[4] = "1305031102.3 1 two 3 0 0 0 1"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as error:
        read_validated(tmp_path, "tum", "train", mode="quick")
    assert "expected a number for ty" in str(error.value) and "missing before it" not in str(error.value)
