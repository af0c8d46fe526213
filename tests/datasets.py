"""Tiny datasets of each on-disk format (docs/design.md §3), written from known poses, for tests.

Poses go in as 4×4 camera-to-world float64 numpy matrices (translation = camera centre, metres)
and each writer stores them in its format's own convention (Cambridge: world-to-camera
quaternion), so that a reader that gets a convention wrong gives back different poses. Images
are small PNGs (16×16 by default) written with OpenCV; readers never decode them.

Typical use::

    poses = known_poses(6)
    root = write_seven_scenes(tmp_path, {"seq-01": poses, "seq-02": poses}, train=["seq-01"], test=["seq-02"])
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import torch

from vipr.core.geometry import matrix_to_quaternion, quaternion_conjugate

__all__ = [
    "rotation",
    "pose_matrix",
    "known_poses",
    "quaternion_of",
    "write_image",
    "write_depth",
    "write_seven_scenes",
    "write_cambridge",
    "write_industry_csv",
]

CSV_COLUMNS = ("image", "x", "y", "z", "qw", "qx", "qy", "qz")


def rotation(axis: str, degrees: float) -> np.ndarray:
    """The ``(3, 3)`` rotation by ``degrees`` (right-handed) about the ``"x"``, ``"y"`` or ``"z"`` axis."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    matrices = {
        "x": [[1, 0, 0], [0, c, -s], [0, s, c]],
        "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
        "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]],
    }
    return np.array(matrices[axis], dtype=np.float64)


def pose_matrix(rotation_matrix: np.ndarray, centre: tuple[float, float, float]) -> np.ndarray:
    """The ``(4, 4)`` camera-to-world matrix of a camera at ``centre`` with orientation ``rotation_matrix``."""
    matrix = np.eye(4)
    matrix[:3, :3] = rotation_matrix
    matrix[:3, 3] = centre
    return matrix


def known_poses(count: int, offset: float = 0.0) -> list[np.ndarray]:
    """``count`` distinct camera-to-world poses along a path: turning about z, tilting about x.

    Frame i is at centre ``(offset + 0.1 i, 0.5 - 0.05 i, 1.5)`` with rotation
    ``Rz(40 i - 100°) · Rx(-90° + 5 i)``, so that camera centre and ``-Rᵀt`` differ and some
    rotations have negative-w quaternions in one hemisphere.
    """
    return [
        pose_matrix(
            rotation("z", 40.0 * index - 100.0) @ rotation("x", -90.0 + 5.0 * index),
            (offset + 0.1 * index, 0.5 - 0.05 * index, 1.5),
        )
        for index in range(count)
    ]


def quaternion_of(matrix: np.ndarray) -> np.ndarray:
    """The camera-to-world quaternion ``(4,)`` (w, x, y, z), w >= 0, of a ``(4, 4)`` or ``(3, 3)`` matrix."""
    return matrix_to_quaternion(torch.from_numpy(np.asarray(matrix)[:3, :3].copy())).numpy()


def write_image(path: Path, size: int = 16, value: int = 128) -> Path:
    """A ``size × size`` grey 3-channel image at ``path`` (PNG or JPEG by suffix)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.full((size, size, 3), value, dtype=np.uint8)):
        raise OSError(f"cv2 could not write {path}")
    return path


def write_depth(path: Path, millimetres: np.ndarray) -> Path:
    """A uint16 depth PNG (millimetres) at ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.asarray(millimetres, dtype=np.uint16)):
        raise OSError(f"cv2 could not write {path}")
    return path


def _pose_text(matrix: np.ndarray, released: bool) -> str:
    if released:
        # As in the released 7-Scenes: 8 significant digits with 3-digit exponents
        # ("9.9935108e-001"), tab separated, trailing whitespace, CRLF.
        return "".join("\t".join(_released_number(value) for value in row) + "\t \r\n" for row in matrix)
    return "".join(" ".join(repr(float(value)) for value in row) + "\n" for row in matrix)


def _released_number(value: float) -> str:
    mantissa, exponent = f"{value:.7e}".split("e")
    return f"{mantissa}e{exponent[0]}{int(exponent[1:]):03d}"


def _write_split(path: Path, lines: list[str], released: bool) -> None:
    if released:
        text = "# released-style split file\r\n" + "".join(f"{line}  \r\n" for line in lines) + "\r\n"
    else:
        text = "".join(f"{line}\n" for line in lines)
    path.write_bytes(text.encode())


def write_seven_scenes(
    root: Path,
    sequences: dict[str, list[np.ndarray]],
    train: list[str],
    test: list[str],
    *,
    scene: str = "scene",
    depth: bool = True,
    intrinsics: dict | None = None,
    catalogue: dict | None = None,
    released: bool = False,
    image_size: int = 16,
) -> Path:
    """Write a 7-Scenes-layout scene ``root/<scene>`` and return its folder.

    Args:
        sequences: per folder name (``"seq-01"``) the camera-to-world ``(4, 4)`` matrices.
        train, test: folder names listed in TrainSplit.txt / TestSplit.txt (as ``sequenceN``).
        depth: write ``frame-XXXXXX.depth.png`` (1000 mm everywhere; with ``released`` a
            65535 hole at pixel (0, 0) and an invalid 0 at (0, 1)).
        intrinsics: written as intrinsics.json where given.
        catalogue: written as sequences.json where given.
        released: write the released 7-Scenes quirks: ``#`` comments, CRLF and trailing
            whitespace in split and pose files, %e numbers, 65535 depth holes.
    """
    folder = root / scene
    folder.mkdir(parents=True, exist_ok=True)
    for name, matrices in sequences.items():
        sequence_folder = folder / name
        sequence_folder.mkdir(exist_ok=True)
        for index, matrix in enumerate(matrices):
            stem = sequence_folder / f"frame-{index:06d}"
            write_image(stem.with_name(stem.name + ".color.png"), image_size)
            stem.with_name(stem.name + ".pose.txt").write_bytes(_pose_text(matrix, released).encode())
            if depth:
                millimetres = np.full((image_size, image_size), 1000, dtype=np.uint16)
                if released:
                    millimetres[0, 0] = 65535
                    millimetres[0, 1] = 0
                write_depth(stem.with_name(stem.name + ".depth.png"), millimetres)
    for file_name, names in (("TrainSplit.txt", train), ("TestSplit.txt", test)):
        lines = [f"sequence{int(name.removeprefix('seq-'))}" for name in names]
        _write_split(folder / file_name, lines, released)
    if intrinsics is not None:
        (folder / "intrinsics.json").write_text(json.dumps(intrinsics))
    if catalogue is not None:
        (folder / "sequences.json").write_text(json.dumps(catalogue))
    return folder


def write_cambridge(
    root: Path,
    train: dict[str, list[np.ndarray]],
    test: dict[str, list[np.ndarray]],
    *,
    reverse_rows: bool = False,
    image_size: int = 16,
) -> Path:
    """Write a Cambridge Landmarks landmark folder at ``root`` and return it.

    ``train`` / ``test``: per folder (``"seq1"``) the camera-to-world ``(4, 4)`` matrices,
    stored as ``seqN/frameXXXXX.png X Y Z W P Q R`` with the *world-to-camera* quaternion (the
    conjugate of ours), as the dataset does; frames are numbered from 1. ``reverse_rows``
    writes the rows in reverse order (the reader sorts by frame name).
    """
    root.mkdir(parents=True, exist_ok=True)
    for file_name, sequences in (("dataset_train.txt", train), ("dataset_test.txt", test)):
        rows = []
        for name, matrices in sequences.items():
            for index, matrix in enumerate(matrices, start=1):
                image = f"{name}/frame{index:05d}.png"
                write_image(root / image, image_size)
                world_to_camera = quaternion_conjugate(torch.from_numpy(quaternion_of(matrix))).numpy()
                values = [*matrix[:3, 3], *world_to_camera]
                rows.append(image + " " + " ".join(repr(float(value)) for value in values))
        if reverse_rows:
            rows.reverse()
        header = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
        (root / file_name).write_text(header + "".join(row + "\n" for row in rows))
    return root


def write_industry_csv(
    root: Path,
    recordings: dict[str, dict[str, list[np.ndarray]]],
    *,
    train: list[str] | None = None,
    test: list[str] | None = None,
    camera_column: bool = False,
    timestamp_column: bool = False,
    columns: tuple[str, ...] | None = None,
    reverse_rows: bool = False,
    image_suffix: str = ".png",
    image_size: int = 16,
) -> Path:
    """Write the Industry-style CSV layout at ``root`` and return it.

    Args:
        recordings: per recording folder, per camera name, the camera-to-world ``(4, 4)``
            matrices. Rows are interleaved frame by frame across cameras; images are
            ``<camera>_<index>.png``; frame i of camera k has timestamp ``0.1 i + 0.01 k``.
        train, test: written as TrainSplit.txt / TestSplit.txt where given.
        camera_column, timestamp_column: write those optional columns.
        columns: the header's column order (default: image,x,y,z,qw,qx,qy,qz, then the
            optional ones).
        reverse_rows: write the data rows in reverse order.
    """
    root.mkdir(parents=True, exist_ok=True)
    if columns is None:
        columns = CSV_COLUMNS
        columns += ("timestamp",) if timestamp_column else ()
        columns += ("camera",) if camera_column else ()
    for recording, cameras in recordings.items():
        folder = root / recording
        rows = []
        length = max(len(matrices) for matrices in cameras.values())
        for index in range(length):
            for camera_index, (camera, matrices) in enumerate(cameras.items()):
                if index >= len(matrices):
                    continue
                matrix = matrices[index]
                image = f"{camera}_{index:05d}{image_suffix}"
                write_image(folder / "images" / image, image_size)
                w, x, y, z = quaternion_of(matrix)
                values = {
                    "image": image,
                    "x": matrix[0, 3], "y": matrix[1, 3], "z": matrix[2, 3],
                    "qw": w, "qx": x, "qy": y, "qz": z,
                    "timestamp": round(0.1 * index + 0.01 * camera_index, 6),
                    "camera": camera,
                }
                rows.append([str(values[column]) if column in ("image", "camera") else repr(float(values[column]))
                             for column in columns])
        if reverse_rows:
            rows.reverse()
        with (folder / "poses.csv").open("w", newline="") as file:
            writer = csv.writer(file)
            writer.writerow(columns)
            writer.writerows(rows)
    for file_name, names in (("TrainSplit.txt", train), ("TestSplit.txt", test)):
        if names is not None:
            (root / file_name).write_text("".join(f"{name}\n" for name in names))
    return root


def pose_datamodule(root, **arguments):
    """A PoseDataModule on ``root`` from flat keyword arguments: the dataset section's keys
    (``short_side``, ``crop``, ``flow``, ``num_workers``, …) go to its ``dataset``, the rest to the
    module; a ``flow`` means the module loads zone features."""
    from dataclasses import fields

    from vipr.data.datamodule import PoseDataModule
    from vipr.data.settings import DatasetSettings

    names = {field.name for field in fields(DatasetSettings)}
    dataset = {key: value for key, value in arguments.items() if key in names}
    module = {key: value for key, value in arguments.items() if key not in names}
    module.setdefault("zones", dataset.get("flow") is not None)
    if dataset.get("flow") is None:
        dataset.pop("flow", None)
    return PoseDataModule(DatasetSettings(root=str(root), **dataset), **module)
