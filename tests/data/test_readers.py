"""Dataset readers (docs/design.md §3): poses come out in our convention, streams and windows are
right, the released datasets' quirks read, and every malformed input is a DataError that names
its file (and line)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from datasets import (
    known_poses,
    pose_matrix,
    quaternion_of,
    rotation,
    write_cambridge,
    write_depth,
    write_image,
    write_industry_csv,
    write_seven_scenes,
)
from helpers import data_error
from vipr.data import FORMATS, Intrinsics, make_windows, read_depth, read_sequences
from vipr.data.cambridge import read_cambridge
from vipr.data.industry_csv import read_industry_csv
from vipr.data.sevenscenes import read_seven_scenes
from vipr.core.errors import DataError
from vipr.core.geometry import quaternion_to_matrix

HALF = math.sqrt(0.5)


def as_tensor(matrices: list[np.ndarray]) -> torch.Tensor:
    return torch.tensor(np.stack(matrices), dtype=torch.float64)


def assert_poses(sequence, matrices: list[np.ndarray], atol: float = 1e-9) -> None:
    """The sequence's positions and rotations equal the camera-to-world ``matrices``."""
    expected = as_tensor(matrices)
    torch.testing.assert_close(sequence.positions, expected[:, :3, 3], atol=atol, rtol=0)
    torch.testing.assert_close(quaternion_to_matrix(sequence.quaternions), expected[:, :3, :3], atol=atol, rtol=0)
    assert sequence.positions.dtype == sequence.quaternions.dtype == torch.float64
    assert bool((sequence.quaternions[:, 0] >= 0).all())
    torch.testing.assert_close(sequence.quaternions.norm(dim=-1), torch.ones(len(sequence), dtype=torch.float64))


# --- 7-Scenes layout ---------------------------------------------------------------------------


def test_seven_scenes_poses_in_our_convention(tmp_path):
    poses = known_poses(6)
    write_seven_scenes(tmp_path, {"seq-01": poses, "seq-02": known_poses(5, offset=3.0)}, ["seq-01"], ["seq-02"])

    (sequence,) = read_seven_scenes(tmp_path, "train")
    assert sequence.name == "scene/seq-01"
    assert (sequence.scene, sequence.camera) == ("scene", "cam0")
    assert sequence.images == tuple(tmp_path / "scene/seq-01" / f"frame-{i:06d}.color.png" for i in range(6))
    assert sequence.depths == tuple(tmp_path / "scene/seq-01" / f"frame-{i:06d}.depth.png" for i in range(6))
    assert_poses(sequence, poses)
    (test_sequence,) = read_seven_scenes(tmp_path, "test")
    assert test_sequence.name == "scene/seq-02"
    assert_poses(test_sequence, known_poses(5, offset=3.0))


def test_seven_scenes_camera_centre_is_the_pose_translation(tmp_path):
    # A camera at (1, 2, 3) looking along world +x: the file's translation column is the centre,
    # not the world-to-camera translation -Rᵀ t (which would be (2, 3, -1) here).
    looking_along_x = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    poses = [pose_matrix(looking_along_x, (1.0 + 0.1 * i, 2.0, 3.0)) for i in range(4)]
    write_seven_scenes(tmp_path, {"seq-01": poses}, ["seq-01"], ["seq-01"])

    (sequence,) = read_seven_scenes(tmp_path, "train")
    torch.testing.assert_close(sequence.positions[0], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    optical_axis = quaternion_to_matrix(sequence.quaternions[0]) @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(optical_axis, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))


def test_seven_scenes_quaternion_is_wxyz(tmp_path):
    # 90° about z is (w, x, y, z) = (√½, 0, 0, √½); an (x, y, z, w) misread would give (√½, 0, √½, 0)
    # (90° about y) and fail.
    poses = [pose_matrix(rotation("z", 90.0), (0.0, 0.0, float(i))) for i in range(4)]
    write_seven_scenes(tmp_path, {"seq-01": poses}, ["seq-01"], ["seq-01"])

    (sequence,) = read_seven_scenes(tmp_path, "train")
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([HALF, 0.0, 0.0, HALF], dtype=torch.float64))


def test_seven_scenes_frames_in_numeric_order(tmp_path):
    poses = known_poses(12)
    folder = write_seven_scenes(tmp_path, {"seq-01": poses}, ["seq-01"], ["seq-01"], depth=False)
    # Unpadded numbers sort as text as 1, 10, 11, 2, ...; the reader sorts by value.
    for index in range(12):
        for kind in ("color.png", "pose.txt"):
            (folder / "seq-01" / f"frame-{index:06d}.{kind}").rename(folder / "seq-01" / f"frame-{index}.{kind}")

    (sequence,) = read_seven_scenes(tmp_path, "train")
    assert [path.name for path in sequence.images] == [f"frame-{index}.color.png" for index in range(12)]
    assert sequence.depths is None
    assert_poses(sequence, poses)


def test_released_seven_scenes_reads_as_it_is(tmp_path):
    poses = known_poses(5)
    folder = write_seven_scenes(
        tmp_path, {"seq-01": poses, "seq-03": poses, "seq-02": poses}, ["seq-03", "seq-01"], ["seq-02"],
        scene="chess", released=True,
    )
    assert b"\r\n" in (folder / "TrainSplit.txt").read_bytes()
    assert (folder / "TrainSplit.txt").read_text().startswith("#")
    assert b"e-001" in (folder / "seq-01/frame-000000.pose.txt").read_bytes()
    assert not (folder / "intrinsics.json").exists() and not (folder / "sequences.json").exists()

    sequences = read_seven_scenes(tmp_path, "train")
    assert [sequence.name for sequence in sequences] == ["chess/seq-03", "chess/seq-01"]  # split-file order
    for sequence in sequences:
        assert sequence.intrinsics == Intrinsics.seven_scenes()
        assert (sequence.camera, sequence.metadata) == ("cam0", {})
        assert_poses(sequence, poses, atol=1e-6)  # 8 significant digits in the file


def test_read_depth_metres_and_invalid_holes(tmp_path):
    millimetres = np.array([[0, 65535, 1500], [1, 2000, 65534]], dtype=np.uint16)
    depth = read_depth(write_depth(tmp_path / "frame-000000.depth.png", millimetres))
    assert depth.dtype == np.float32 and depth.shape == (2, 3)
    np.testing.assert_allclose(depth, [[0.0, 0.0, 1.5], [0.001, 2.0, 65.534]], rtol=1e-6)


def test_read_depth_rejects_colour_and_missing_files(tmp_path):
    colour = write_image(tmp_path / "colour.png")
    data_error(lambda: read_depth(colour), str(colour), "uint16")
    data_error(lambda: read_depth(tmp_path / "none.png"), str(tmp_path / "none.png"))


def test_seven_scenes_intrinsics_and_catalogue(tmp_path):
    intrinsics = {"fx": 20.0, "fy": 21.0, "cx": 7.5, "cy": 7.5, "width": 16, "height": 16}
    catalogue = {
        "seq-01": {"camera": "cam1", "trajectory": "zigzag", "split": "train"},
        "seq-02": {"trajectory": "diagonal"},
    }
    write_seven_scenes(
        tmp_path, {"seq-01": known_poses(4), "seq-02": known_poses(4)}, ["seq-01", "seq-02"], ["seq-02"],
        intrinsics=intrinsics, catalogue=catalogue,
    )

    first, second = read_seven_scenes(tmp_path, "train")
    assert first.intrinsics == Intrinsics(**intrinsics)
    assert (first.camera, first.metadata) == ("cam1", {"trajectory": "zigzag", "split": "train"})
    assert (second.camera, second.metadata) == ("cam0", {"trajectory": "diagonal"})


def test_seven_scenes_scenes_argument_and_scene_root(tmp_path):
    for scene in ("fire", "chess", "heads"):
        write_seven_scenes(tmp_path, {"seq-01": known_poses(4)}, ["seq-01"], ["seq-01"], scene=scene)
    (tmp_path / "notes").mkdir()  # a folder without split files is not a scene

    assert [s.name for s in read_seven_scenes(tmp_path, "train")] == ["chess/seq-01", "fire/seq-01", "heads/seq-01"]
    assert [s.name for s in read_seven_scenes(tmp_path, "test", scenes=["heads", "chess"])] == [
        "heads/seq-01", "chess/seq-01",
    ]
    # A scene folder given as the root is read as that one scene.
    assert [s.name for s in read_seven_scenes(tmp_path / "fire", "train")] == ["fire/seq-01"]


def test_windows_of_four_per_stream(tmp_path):
    write_seven_scenes(tmp_path, {"seq-01": known_poses(6), "seq-02": known_poses(5)}, ["seq-01", "seq-02"], ["seq-01"])

    sequences = read_seven_scenes(tmp_path, "train")
    windows = make_windows(sequences)
    assert [(window.sequence.name, window.start) for window in windows] == [
        ("scene/seq-01", 0), ("scene/seq-01", 1), ("scene/seq-01", 2), ("scene/seq-02", 0), ("scene/seq-02", 1),
    ]
    assert all(len(window.images) == 4 for window in windows)
    # The last window of seq-01 ends at its last frame; none reaches into seq-02.
    assert windows[2].images[-1] == sequences[0].images[-1]


def test_seven_scenes_reads_thousands_of_frames_without_decoding_images(tmp_path, monkeypatch):
    poses = known_poses(40)
    frames = 3000
    folder = write_seven_scenes(tmp_path, {"seq-01": poses[:4]}, ["seq-01"], ["seq-01"], depth=False)
    sequence_folder = folder / "seq-01"
    colour = (sequence_folder / "frame-000000.color.png").read_bytes()
    for index in range(4, frames):
        pose = poses[index % len(poses)]
        (sequence_folder / f"frame-{index:06d}.color.png").write_bytes(colour)
        (sequence_folder / f"frame-{index:06d}.pose.txt").write_text(
            "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in pose)
        )

    def refuse(*args, **kwargs):
        raise AssertionError("a reader decoded an image")

    # Readers record paths only (speed is measured in benchmarks/, not asserted here).
    monkeypatch.setattr(cv2, "imread", refuse)
    monkeypatch.setattr(cv2, "imdecode", refuse)
    (sequence,) = read_seven_scenes(tmp_path, "train")
    assert len(sequence) == frames
    torch.testing.assert_close(sequence.positions[41], torch.from_numpy(poses[1][:3, 3]))


# --- Cambridge Landmarks -----------------------------------------------------------------------


def test_cambridge_world_to_camera_quaternion_becomes_camera_to_world(tmp_path):
    # Pin on hand-written numbers: the file's quaternion rotates world into camera coordinates.
    # A camera whose optical axis (camera +z) points along world +x has the camera-to-world
    # rotation columns (0,-1,0), (0,0,-1), (1,0,0); its world-to-camera quaternion is
    # (0.5, 0.5, -0.5, 0.5), so the camera-to-world one is its conjugate (0.5, -0.5, 0.5, -0.5).
    write_cambridge(tmp_path, {"seq1": known_poses(4)}, {"seq1": known_poses(4)})
    header = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
    rows = "".join(f"seq1/frame{i:05d}.png {1.0 + i} 2.0 3.0 0.5 0.5 -0.5 0.5\n" for i in range(1, 5))
    (tmp_path / "dataset_train.txt").write_text(header + rows)

    (sequence,) = read_cambridge(tmp_path, "train")
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([0.5, -0.5, 0.5, -0.5], dtype=torch.float64))
    optical_axis = quaternion_to_matrix(sequence.quaternions[0]) @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(optical_axis, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close(sequence.positions[0], torch.tensor([2.0, 2.0, 3.0], dtype=torch.float64))


def test_cambridge_groups_by_sequence_and_sorts_by_frame(tmp_path):
    train = {"seq10": known_poses(4, offset=10.0), "seq2": known_poses(12, offset=2.0)}
    write_cambridge(tmp_path / "KingsCollege", train, {"seq1": known_poses(4)}, reverse_rows=True)

    sequences = read_cambridge(tmp_path / "KingsCollege", "train")
    assert [sequence.name for sequence in sequences] == ["KingsCollege/seq2", "KingsCollege/seq10"]
    assert sequences[0].images[0] == tmp_path / "KingsCollege/seq2/frame00001.png"
    assert [path.name for path in sequences[0].images] == [f"frame{i:05d}.png" for i in range(1, 13)]
    assert_poses(sequences[0], train["seq2"])
    assert_poses(sequences[1], train["seq10"])
    assert sequences[0].intrinsics is None and sequences[0].camera == "cam0"
    # A folder of landmarks reads every landmark, or the named ones.
    assert [s.name for s in read_cambridge(tmp_path, "test")] == ["KingsCollege/seq1"]
    assert [s.name for s in read_cambridge(tmp_path, "test", scenes=["KingsCollege"])] == ["KingsCollege/seq1"]


def test_cambridge_crlf_and_negative_w(tmp_path):
    write_cambridge(tmp_path, {"seq1": known_poses(4)}, {"seq1": known_poses(4)})
    header = "Visual Landmark Dataset V1\r\nImageFile, Camera Position [X Y Z W P Q R]\r\n\r\n"
    # -q is the same rotation as q: the reader returns w >= 0 either way.
    rows = "".join(f"seq1/frame{i:05d}.png 0 0 0 -0.5 -0.5 0.5 -0.5\r\n" for i in range(1, 5))
    (tmp_path / "dataset_train.txt").write_bytes((header + rows).encode())

    (sequence,) = read_cambridge(tmp_path, "train")
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([0.5, -0.5, 0.5, -0.5], dtype=torch.float64))


# --- Industry-style CSV ------------------------------------------------------------------------


def test_csv_poses_in_our_convention(tmp_path):
    poses = known_poses(5)
    write_industry_csv(tmp_path / "industry", {"run1": {"cam0": poses}})

    (sequence,) = read_industry_csv(tmp_path / "industry", "train")
    assert (sequence.name, sequence.scene, sequence.camera) == ("industry/run1", "industry", "cam0")
    assert sequence.images == tuple(tmp_path / "industry/run1/images" / f"cam0_{i:05d}.png" for i in range(5))
    assert sequence.timestamps is None and sequence.intrinsics is None
    assert_poses(sequence, poses)


def test_csv_columns_are_read_by_name(tmp_path):
    # The same poses with the quaternion written x, y, z, w (TUM order) and the position last:
    # the reader follows the header, so nothing changes. Reading by position would misread them.
    poses = [pose_matrix(rotation("z", 90.0), (0.0, 0.0, float(i))) for i in range(4)]
    write_industry_csv(tmp_path, {"run1": {"cam0": poses}}, columns=("image", "qx", "qy", "qz", "qw", "x", "y", "z"))
    assert (tmp_path / "run1/poses.csv").read_text().splitlines()[0] == "image,qx,qy,qz,qw,x,y,z"

    (sequence,) = read_industry_csv(tmp_path, "train")
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([HALF, 0.0, 0.0, HALF], dtype=torch.float64))
    assert_poses(sequence, poses)


def test_csv_cameras_become_separate_streams_in_timestamp_order(tmp_path):
    cameras = {"cam1": known_poses(5, offset=1.0), "cam0": known_poses(4)}
    write_industry_csv(
        tmp_path, {"run1": cameras}, camera_column=True, timestamp_column=True, reverse_rows=True
    )

    sequences = read_industry_csv(tmp_path, "test")
    assert [(s.name, s.camera, len(s)) for s in sequences] == [
        (f"{tmp_path.name}/run1/cam0", "cam0", 4), (f"{tmp_path.name}/run1/cam1", "cam1", 5),
    ]
    for sequence in sequences:
        assert_poses(sequence, cameras[sequence.camera])
        assert bool((sequence.timestamps[1:] > sequence.timestamps[:-1]).all())
    assert [path.name for path in sequences[1].images] == [f"cam1_{i:05d}.png" for i in range(5)]
    windows = make_windows(sequences)
    assert [(w.sequence.camera, w.start) for w in windows] == [("cam0", 0), ("cam1", 0), ("cam1", 1)]


def test_csv_without_timestamps_keeps_file_order(tmp_path):
    poses = known_poses(4)
    write_industry_csv(tmp_path, {"run1": {"cam0": poses}}, camera_column=True, reverse_rows=True)

    (sequence,) = read_industry_csv(tmp_path, "train")
    assert [path.name for path in sequence.images] == [f"cam0_{i:05d}.png" for i in (3, 2, 1, 0)]
    assert_poses(sequence, poses[::-1])


def test_csv_split_files_select_sequences(tmp_path):
    recordings = {name: {"cam0": known_poses(4)} for name in ("zigzag", "diagonal", "cross")}
    write_industry_csv(tmp_path, recordings, train=["zigzag"], test=["cross", "diagonal"], image_suffix=".jpg")

    assert [s.name for s in read_industry_csv(tmp_path, "train")] == [f"{tmp_path.name}/zigzag"]
    scene = tmp_path.name
    assert [s.name for s in read_industry_csv(tmp_path, "test")] == [f"{scene}/cross", f"{scene}/diagonal"]
    assert read_industry_csv(tmp_path, "test")[0].images[0].suffix == ".jpg"


def test_csv_normalises_quaternions_to_w_positive(tmp_path):
    write_industry_csv(tmp_path, {"run1": {"cam0": known_poses(4)}})
    lines = (tmp_path / "run1/poses.csv").read_text().splitlines()
    # Negated and 0.5 % too long: still the same rotation, read back unit norm with w >= 0.
    lines[1] = "cam0_00000.png,0,0,0,-0.5025,-0.5025,0.5025,-0.5025"
    (tmp_path / "run1/poses.csv").write_text("\n".join(lines) + "\n")

    (sequence,) = read_industry_csv(tmp_path, "train")
    torch.testing.assert_close(sequence.quaternions[0], torch.tensor([0.5, 0.5, -0.5, 0.5], dtype=torch.float64))


# --- registry ----------------------------------------------------------------------------------


def test_registry_dispatches_every_format(tmp_path):
    poses = known_poses(4)
    write_seven_scenes(tmp_path / "seven", {"seq-01": poses}, ["seq-01"], ["seq-01"])
    write_cambridge(tmp_path / "cambridge", {"seq1": poses}, {"seq1": poses})
    write_industry_csv(tmp_path / "csv", {"run1": {"cam0": poses}})
    tum = tmp_path / "tum" / "run1"
    tum_lines = [f"{index / 30:.6f} " + " ".join(f"{v:.12f}" for v in [*pose[:3, 3], *quaternion_of(pose)[[1, 2, 3, 0]]])
                 for index, pose in enumerate(poses)]
    tum.mkdir(parents=True)
    (tum / "groundtruth.txt").write_text("\n".join(tum_lines) + "\n")
    for index in range(len(poses)):
        write_image(tum / "rgb" / f"{index / 30:.6f}.png")
    from vipr.data.rosbag_export import write_bag_dataset

    seven = read_sequences(tmp_path / "seven", "7scenes", "train")
    write_bag_dataset(seven, read_sequences(tmp_path / "seven", "7scenes", "test"), tmp_path / "bags")
    roots = {"7scenes": tmp_path / "seven", "cambridge": tmp_path / "cambridge", "csv": tmp_path / "csv",
             "tum": tmp_path / "tum", "rosbag": tmp_path / "bags"}
    assert FORMATS == ("7scenes", "cambridge", "csv", "tum", "rosbag")

    for format in FORMATS:
        (sequence,) = read_sequences(str(roots[format]), format, "train")
        assert_poses(sequence, poses)


def test_registry_rejects_unknown_format_and_split(tmp_path):
    data_error(lambda: read_sequences(tmp_path, "kitti", "train"), "'kitti'", "7scenes, cambridge, csv, tum, rosbag")
    data_error(lambda: read_sequences(tmp_path, "7scenes", "val"), "'val'", "train, test")


# --- errors ------------------------------------------------------------------------------------


@pytest.mark.parametrize("format", FORMATS)
def test_missing_root(tmp_path, format):
    missing = tmp_path / "nowhere"
    data_error(lambda: read_sequences(missing, format, "train"), str(missing), "does not exist")


# A bag dataset names its bags in rosbag.yaml rather than finding scene folders (tests/data/test_rosbag.py).
FOLDER_FORMATS = [format for format in FORMATS if format != "rosbag"]


@pytest.mark.parametrize("format", FOLDER_FORMATS)
def test_missing_scene(tmp_path, format):
    poses = known_poses(4)
    write_seven_scenes(tmp_path, {"seq-01": poses}, ["seq-01"], ["seq-01"])
    data_error(
        lambda: read_sequences(tmp_path, format, "train", scenes=["kitchen"]),
        "missing scene 'kitchen'", str(tmp_path / "kitchen"),
    )


@pytest.mark.parametrize("format", FOLDER_FORMATS)
def test_root_without_any_scene(tmp_path, format):
    (tmp_path / "empty").mkdir()
    data_error(lambda: read_sequences(tmp_path, format, "train"), str(tmp_path), "no scenes found")


@pytest.fixture
def seven_scenes(tmp_path) -> Path:
    """A valid 7-Scenes scene folder with seq-01 (train, 5 frames) and seq-02 (test, 4 frames)."""
    return write_seven_scenes(tmp_path, {"seq-01": known_poses(5), "seq-02": known_poses(4)}, ["seq-01"], ["seq-02"])


def read_seven_scenes_train(folder: Path):
    return lambda: read_seven_scenes(folder.parent, "train")


def test_seven_scenes_missing_split_file(seven_scenes):
    (seven_scenes / "TestSplit.txt").unlink()
    data_error(
        lambda: read_seven_scenes(seven_scenes.parent, "test"), "missing split file", str(seven_scenes / "TestSplit.txt")
    )


def test_seven_scenes_empty_split(seven_scenes):
    (seven_scenes / "TrainSplit.txt").write_text("# nothing yet\n\n")
    data_error(read_seven_scenes_train(seven_scenes), str(seven_scenes / "TrainSplit.txt"), "no sequences listed")


def test_seven_scenes_split_lists_missing_folder(seven_scenes):
    (seven_scenes / "TrainSplit.txt").write_text("sequence1\n# comment\nsequence7\n")
    data_error(
        read_seven_scenes_train(seven_scenes),
        f"{seven_scenes / 'TrainSplit.txt'}:3", "'sequence7'", str(seven_scenes / "seq-07"),
    )


def test_seven_scenes_malformed_split_line(seven_scenes):
    (seven_scenes / "TrainSplit.txt").write_text("sequence1\nseq-02\n")
    data_error(read_seven_scenes_train(seven_scenes), f"{seven_scenes / 'TrainSplit.txt'}:2", "sequence1", "'seq-02'")


def test_seven_scenes_too_few_frames(seven_scenes):
    for kind in ("color.png", "pose.txt", "depth.png"):
        (seven_scenes / f"seq-02/frame-000003.{kind}").unlink()
    data_error(lambda: read_seven_scenes(seven_scenes.parent, "test"), "scene/seq-02", "3 frames", "at least 4")


@pytest.mark.parametrize(
    ("text", "line", "expected"),
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1\n0 0 0 1\n", 3, "expected 4 numbers per row"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", None, "got 3 rows"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n0 0 0 1\n", 5, "fifth row"),
        ("1 0 0 0\n0 one 0 0\n0 0 1 0\n0 0 0 1\n", 2, "'one'"),
        ("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", 1, "finite"),
        ("1 0 0 0\n0 1 0 inf\n0 0 1 0\n0 0 0 1\n", 2, "finite"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", 4, "bottom row 0 0 0 1"),
        ("\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0.5 0 0 1\n", 5, "bottom row 0 0 0 1"),
    ],
)
def test_seven_scenes_malformed_pose_file(seven_scenes, text, line, expected):
    path = seven_scenes / "seq-01/frame-000002.pose.txt"
    path.write_text(text)
    location = f"{path}:{line}:" if line is not None else f"{path}:"
    data_error(read_seven_scenes_train(seven_scenes), location, expected)


def test_seven_scenes_non_rotation_matrix(seven_scenes):
    path = seven_scenes / "seq-01/frame-000003.pose.txt"
    path.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")  # a scale, not a rotation
    data_error(read_seven_scenes_train(seven_scenes), str(path), "not a rotation matrix")
    path.write_text("-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")  # a reflection, det -1
    data_error(read_seven_scenes_train(seven_scenes), str(path), "not a rotation matrix")


def test_seven_scenes_pose_without_colour_image(seven_scenes):
    (seven_scenes / "seq-01/frame-000001.color.png").unlink()
    data_error(
        read_seven_scenes_train(seven_scenes),
        str(seven_scenes / "seq-01/frame-000001.pose.txt"), "missing colour image",
        str(seven_scenes / "seq-01/frame-000001.color.png"),
    )


def test_seven_scenes_colour_image_without_pose(seven_scenes):
    (seven_scenes / "seq-01/frame-000004.pose.txt").unlink()
    data_error(
        read_seven_scenes_train(seven_scenes),
        str(seven_scenes / "seq-01/frame-000004.color.png"), "missing pose file",
        str(seven_scenes / "seq-01/frame-000004.pose.txt"),
    )


def test_seven_scenes_partial_depth(seven_scenes):
    (seven_scenes / "seq-01/frame-000000.depth.png").unlink()
    data_error(read_seven_scenes_train(seven_scenes), "missing depth image", str(seven_scenes / "seq-01/frame-000000.depth.png"))


def test_seven_scenes_malformed_json(seven_scenes):
    (seven_scenes / "sequences.json").write_text('{"seq-01": {"camera": ""}}')
    data_error(read_seven_scenes_train(seven_scenes), str(seven_scenes / "sequences.json"), "camera")
    (seven_scenes / "sequences.json").write_text('{"seq-01": ')
    data_error(read_seven_scenes_train(seven_scenes), f"{seven_scenes / 'sequences.json'}:1", "expected JSON")
    (seven_scenes / "sequences.json").write_text('["seq-01"]')
    data_error(read_seven_scenes_train(seven_scenes), str(seven_scenes / "sequences.json"), "expected an object")
    (seven_scenes / "sequences.json").unlink()
    (seven_scenes / "intrinsics.json").write_text(json.dumps({"fx": 1.0}))
    data_error(read_seven_scenes_train(seven_scenes), str(seven_scenes / "intrinsics.json"), "fx, fy, cx, cy")


@pytest.fixture
def cambridge(tmp_path) -> Path:
    """A valid Cambridge landmark folder: seq1 (train, 5 frames), seq2 (test, 4 frames)."""
    return write_cambridge(tmp_path / "ShopFacade", {"seq1": known_poses(5)}, {"seq2": known_poses(4)})


def rewrite_line(path: Path, line_number: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line_number - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("row", "expected"),
    [
        ("seq1/frame00002.png 1 2 3 1 0 0", "expected 8 values"),
        ("seq1/frame00002.png 1 2 3 1 0 0 0 9", "expected 8 values"),
        ("seq1/frame00002.png 1 two 3 1 0 0 0", "'two'"),
        ("seq1/frame00002.png 1 2 3 nan 0 0 0", "finite"),
        ("seq1/frame00002.png 1 2 3 0.5 0 0 0", "unit quaternion"),
        ("frame00002.png 1 2 3 1 0 0 0", "seq1/frame00001.png"),
        ("seq1/frame00009.png 1 2 3 1 0 0 0", "missing image"),
        ("seq1/frame00001.png 1 2 3 1 0 0 0", "second time"),
    ],
)
def test_cambridge_malformed_row(cambridge, row, expected):
    path = cambridge / "dataset_train.txt"
    rewrite_line(path, 5, row)  # the second frame row
    data_error(lambda: read_cambridge(cambridge, "train"), f"{path}:5:", expected)


def test_cambridge_missing_header(cambridge):
    path = cambridge / "dataset_train.txt"
    rows = path.read_text().splitlines()[3:]
    path.write_text("\n".join(rows) + "\n")
    data_error(lambda: read_cambridge(cambridge, "train"), f"{path}:1:", "header")
    path.write_text("Visual Landmark Dataset V1\n")
    data_error(lambda: read_cambridge(cambridge, "train"), str(path), "3 header lines")


def test_cambridge_missing_split_file_and_empty_split(cambridge):
    (cambridge / "dataset_test.txt").unlink()
    data_error(lambda: read_cambridge(cambridge, "test"), "missing split file", str(cambridge / "dataset_test.txt"))
    path = cambridge / "dataset_train.txt"
    path.write_text("Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n")
    data_error(lambda: read_cambridge(cambridge, "train"), str(path), "no frames listed")


def test_cambridge_too_few_frames(cambridge):
    path = cambridge / "dataset_test.txt"
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:-1]))
    data_error(lambda: read_cambridge(cambridge, "test"), str(path), "ShopFacade/seq2", "3 frames")


@pytest.fixture
def industry(tmp_path) -> Path:
    """A valid CSV root with run1 (train, 5 frames) and run2 (test, 4 frames), camera column."""
    root = tmp_path / "industry"
    write_industry_csv(
        root, {"run1": {"cam0": known_poses(5)}, "run2": {"cam0": known_poses(4)}},
        train=["run1"], test=["run2"], camera_column=True, timestamp_column=True,
    )
    return root


def read_industry_train(root: Path):
    return lambda: read_industry_csv(root, "train")


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        ("image,x,y,z,qw,qx,qy,timestamp,camera", "lacks column qz"),
        ("image,x,y,z,qw,qx,qy,qz,q_w", "unknown column 'q_w'"),
        ("image,x,y,z,qw,qx,qy,qz,x", "'x' appears twice"),
    ],
)
def test_csv_bad_header(industry, header, expected):
    path = industry / "run1/poses.csv"
    rewrite_line(path, 1, header)
    data_error(read_industry_train(industry), f"{path}:1:", expected)


def test_csv_empty_file(industry):
    path = industry / "run1/poses.csv"
    path.write_text("")
    data_error(read_industry_train(industry), str(path), "empty file", "image,x,y,z,qw,qx,qy,qz")
    path.write_text("image,x,y,z,qw,qx,qy,qz\n")
    data_error(read_industry_train(industry), str(path), "no rows")


@pytest.mark.parametrize(
    ("row", "expected"),
    [
        ("cam0_00001.png,1,2,3,1,0,0,0,0.1", ("expected 10 values",)),
        ("cam0_00001.png,1,2,3,1,0,zero,0,0.1,cam0", ("column qy", "'zero'")),
        ("cam0_00001.png,1,2,inf,1,0,0,0,0.1,cam0", ("column z", "finite")),
        ("cam0_00001.png,1,2,3,1,0,0,0,soon,cam0", ("column timestamp",)),
        ("cam0_00001.png,1,2,3,0.9,0,0,0,0.1,cam0", ("unit quaternion",)),
        ("cam0_00001.png,1,2,3,1,0,0,0,0.1,", ("column camera is empty",)),
        (",1,2,3,1,0,0,0,0.1,cam0", ("column image is empty",)),
        ("cam0_00000.png,1,2,3,1,0,0,0,0.1,cam0", ("second time",)),
        ("cam0_00042.png,1,2,3,1,0,0,0,0.1,cam0", ("missing image",)),
    ],
)
def test_csv_malformed_row(industry, row, expected):
    path = industry / "run1/poses.csv"
    rewrite_line(path, 3, row)  # the second data row
    data_error(read_industry_train(industry), f"{path}:3:", *expected)


def test_csv_image_without_row(industry):
    extra = write_image(industry / "run1/images/cam0_00099.png")
    data_error(read_industry_train(industry), str(extra), "no row", str(industry / "run1/poses.csv"))


def test_csv_missing_images_folder_and_poses(industry):
    for image in (industry / "run2/images").iterdir():
        image.unlink()
    (industry / "run2/images").rmdir()
    data_error(lambda: read_industry_csv(industry, "test"), str(industry / "run2/poses.csv"), "missing image folder")
    (industry / "run1/poses.csv").unlink()
    data_error(read_industry_train(industry), f"{industry / 'TrainSplit.txt'}:1", str(industry / "run1/poses.csv"))


def test_csv_split_errors(industry):
    split = industry / "TrainSplit.txt"
    split.write_text("# first\nrun1\nrun9\n")
    data_error(read_industry_train(industry), f"{split}:3:", "'run9'", str(industry / "run9"))
    split.write_text("# none\n\n")
    data_error(read_industry_train(industry), str(split), "no sequences listed")
    (industry / "TestSplit.txt").unlink()
    data_error(lambda: read_industry_csv(industry, "test"), "missing split file", str(industry / "TestSplit.txt"))


def test_csv_too_few_frames_per_camera(tmp_path):
    write_industry_csv(tmp_path, {"run1": {"cam0": known_poses(4), "cam1": known_poses(3)}}, camera_column=True)
    data_error(
        lambda: read_industry_csv(tmp_path, "train"),
        str(tmp_path / "run1/poses.csv"), f"{tmp_path.name}/run1/cam1", "3 frames",
    )


def test_every_bad_row_of_a_file_is_in_one_error(cambridge, industry):
    path = cambridge / "dataset_train.txt"
    rewrite_line(path, 5, "seq1/frame00002.png 1 2 3 1 0 0")
    rewrite_line(path, 6, "seq1/frame00003.png 1 two 3 1 0 0 0")
    with pytest.raises(DataError) as error:
        read_cambridge(cambridge, "train")
    assert f"{path}:5: expected 8 values" in str(error.value) and f"{path}:6:" in str(error.value)
    path = industry / "run1/poses.csv"
    rewrite_line(path, 3, "cam0_00001.png,1,2,inf,1,0,0,0,0.1,cam0")
    rewrite_line(path, 5, "cam0_00042.png,1,2,3,1,0,0,0,0.1,cam0")
    with pytest.raises(DataError) as error:
        read_industry_csv(industry, "train")
    assert f"{path}:3: expected a finite" in str(error.value) and f"{path}:5: missing image" in str(error.value)
