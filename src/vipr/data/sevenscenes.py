"""Reader for the 7-Scenes layout (docs/design.md §3.1), also what ``vipr synth`` writes.

Layout under ``ROOT``::

    ROOT/<scene>/TrainSplit.txt, TestSplit.txt   lines "sequence1", "sequence3", ... meaning the
                                                  folders seq-01, seq-03; "#" lines are comments,
                                                  blank lines, trailing whitespace and CRLF are fine
    ROOT/<scene>/intrinsics.json                  optional {"fx", "fy", "cx", "cy", "width", "height"};
                                                  without it the 7-Scenes colour camera (525, 640×480)
    ROOT/<scene>/sequences.json                   optional {"seq-01": {"camera": "cam0", ...}, ...}:
                                                  "camera" becomes Sequence.camera, the rest
                                                  Sequence.metadata
    ROOT/<scene>/seq-XX/frame-XXXXXX.color.png    colour image
    ROOT/<scene>/seq-XX/frame-XXXXXX.depth.png    optional depth, uint16 millimetres, 0 (and, in the
                                                  released 7-Scenes, 65535) = invalid
    ROOT/<scene>/seq-XX/frame-XXXXXX.pose.txt     4×4 camera-to-world matrix, whitespace separated,
                                                  translation = camera centre in metres

The released 7-Scenes (extracted as it is) reads without any extra file. ``ROOT`` may also be a
single scene folder. Each ``seq-XX`` folder is one camera stream; frames are ordered by their
number. Nothing here decodes an image: the reader lists each sequence folder once, records paths
and parses the small pose files in one pass; :func:`read_depth` is for consumers of depth.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np
import torch

from vipr.data.fields import check_frame_count, parse_number, read_list_file, read_text
from vipr.data.layout import Split, split_file_scenes
from vipr.core.camera import Intrinsics
from vipr.data.records import Sequence
from vipr.core.errors import DataError
from vipr.core.geometry import is_rotation_matrix, matrix_to_quaternion

__all__ = ["read_seven_scenes", "read_pose_file", "read_depth", "SPLIT_FILES"]

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
INTRINSICS_FILE = "intrinsics.json"
CATALOGUE_FILE = "sequences.json"
DEFAULT_CAMERA = "cam0"

_SPLIT_LINE = re.compile(r"sequence(\d+)", re.IGNORECASE)
_FRAME_FILE = re.compile(r"frame-(\d+)\.(color\.png|depth\.png|pose\.txt)")

# Depth PNGs store millimetres; 0 marks "no measurement" and the released 7-Scenes uses 65535.
_INVALID_DEPTH = 65535


def read_seven_scenes(root: str | Path, split: Split, scenes: list[str] | None = None) -> list[Sequence]:
    """Read the ``split`` sequences of the 7-Scenes layout under ``root``.

    Args:
        root: the folder holding the scene folders (or one scene folder itself).
        split: ``"train"`` (TrainSplit.txt) or ``"test"`` (TestSplit.txt).
        scenes: scene folder names to read, in this order; None reads every folder under ``root``
            that holds a split file.

    Returns:
        One :class:`Sequence` per listed ``seq-XX`` folder, scene by scene in split-file order,
        named ``"<scene>/seq-XX"``, with ``(N, 3)`` camera centres and ``(N, 4)`` camera-to-world
        quaternions (w, x, y, z), w >= 0, both float64.
    """
    folders = split_file_scenes(root, split, scenes, SPLIT_FILES)
    return [sequence for scene, folder in folders for sequence in _read_scene(scene, folder, split)]


def _read_scene(scene: str, folder: Path, split: Split) -> list[Sequence]:
    split_path = folder / SPLIT_FILES[split]
    entries = read_list_file(split_path, "split file")
    if not entries:
        raise DataError(f"{split_path}: no sequences listed (expected lines like 'sequence1')")

    sequence_folders: list[Path] = []
    for line_number, entry in entries:
        match = _SPLIT_LINE.fullmatch(entry)
        if match is None:
            raise DataError(f"{split_path}:{line_number}: expected a line like 'sequence1', got {entry!r}")
        sequence_folder = folder / f"seq-{int(match[1]):02d}"
        if not sequence_folder.is_dir():
            raise DataError(
                f"{split_path}:{line_number}: lists {entry!r}, but {sequence_folder} does not exist"
            )
        if sequence_folder in sequence_folders:
            raise DataError(f"{split_path}:{line_number}: lists {entry!r} a second time")
        sequence_folders.append(sequence_folder)

    intrinsics_path = folder / INTRINSICS_FILE
    # The released 7-Scenes has no intrinsics file; its colour camera is the default.
    if intrinsics_path.is_file():
        intrinsics = Intrinsics.from_json(intrinsics_path)
    else:
        intrinsics = Intrinsics.seven_scenes()
    catalogue = _read_catalogue(folder / CATALOGUE_FILE)
    # Every sequence is read, so that one error lists the problems of all of them.
    sequences, problems = [], []
    for sequence_folder in sequence_folders:
        try:
            sequences.append(_read_sequence(scene, sequence_folder, intrinsics, catalogue.get(sequence_folder.name, {})))
        except DataError as error:
            problems.append(str(error))
    if problems:
        raise DataError("\n".join(problems))
    return sequences


def _read_catalogue(path: Path) -> dict[str, dict]:
    """sequences.json as ``{folder name: entry}``; empty where the file is absent."""
    if not path.is_file():
        return {}
    try:
        catalogue = json.loads(read_text(path, "sequence catalogue"))
    except json.JSONDecodeError as error:
        raise DataError(f"{path}:{error.lineno}: expected JSON ({error.msg})") from None
    if not isinstance(catalogue, dict) or not all(isinstance(entry, dict) for entry in catalogue.values()):
        raise DataError(
            f'{path}: expected an object of sequence entries like {{"seq-01": {{"camera": "cam0"}}}}'
        )
    for name, entry in catalogue.items():
        camera = entry.get("camera", DEFAULT_CAMERA)
        if not isinstance(camera, str) or not camera:
            raise DataError(f"{path}: {name}: expected a non-empty string for camera, got {camera!r}")
    return catalogue


def _read_sequence(scene: str, folder: Path, intrinsics: Intrinsics, entry: dict) -> Sequence:
    name = f"{scene}/{folder.name}"
    colours: dict[str, Path] = {}
    depths: dict[str, Path] = {}
    poses: dict[str, Path] = {}
    files_by_kind = {"color.png": colours, "depth.png": depths, "pose.txt": poses}
    # One listing per sequence folder: existence checks come from it, not one stat per file.
    with os.scandir(folder) as listing:
        for item in listing:
            match = _FRAME_FILE.fullmatch(item.name)
            if match is not None:
                files_by_kind[match[2]][match[1]] = Path(item.path)

    frames = sorted(colours.keys() | poses.keys() | depths.keys(), key=int)
    # Problems are collected, one line each, so that a user sees every bad file at once.
    problems: list[str] = []
    for frame in frames:
        if frame not in colours:
            present = poses.get(frame) or depths[frame]
            problems.append(f"{present}: missing colour image {folder / f'frame-{frame}.color.png'}")
        elif frame not in poses:
            problems.append(f"{colours[frame]}: missing pose file {folder / f'frame-{frame}.pose.txt'}")
        elif depths and frame not in depths:
            problems.append(
                f"{colours[frame]}: missing depth image {folder / f'frame-{frame}.depth.png'} "
                f"(other frames of {folder} have one; expected all or none)"
            )
    if problems:
        raise DataError("\n".join(problems))
    check_frame_count(name, len(frames), folder)

    pose_paths = [poses[frame] for frame in frames]
    rows, readable = [], []
    for path in pose_paths:
        try:
            rows.append(read_pose_file(path))
            readable.append(True)
        except DataError as error:
            problems.append(str(error))
            rows.append(np.eye(4).tolist())
            readable.append(False)
    matrices = torch.tensor(rows, dtype=torch.float64)
    rotations = matrices[:, :3, :3]
    valid = is_rotation_matrix(rotations)
    for index in (~valid).nonzero().flatten().tolist():
        if readable[index]:
            problems.append(
                f"{pose_paths[index]}: the upper-left 3×3 block is not a rotation matrix "
                "(expected RᵀR = I and det R = +1 within 1e-3)"
            )
    if problems:
        raise DataError("\n".join(problems))

    metadata = {key: value for key, value in entry.items() if key != "camera"}
    return Sequence(
        name=name,
        scene=scene,
        camera=entry.get("camera", DEFAULT_CAMERA),
        images=tuple(colours[frame] for frame in frames),
        positions=matrices[:, :3, 3].contiguous(),
        quaternions=matrix_to_quaternion(rotations),
        depths=tuple(depths[frame] for frame in frames) if depths else None,
        intrinsics=intrinsics,
        metadata=metadata,
    )


def read_pose_file(path: Path) -> list[list[float]]:
    """The 4×4 camera-to-world matrix in a 7-Scenes ``frame-XXXXXX.pose.txt``, as nested lists.

    Four rows of four whitespace-separated numbers (blank lines ignored); the bottom row must be
    ``0 0 0 1``. The rotation is checked by the caller, batched over a sequence.
    """
    text = read_text(path, "pose file")
    rows: list[list[float]] = []
    row_line = 0
    for line_number, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(rows) == 4:
            raise DataError(
                f"{path}:{line_number}: expected 4 rows of 4 numbers (a 4×4 camera-to-world matrix), "
                "got a fifth row"
            )
        if len(tokens) != 4:
            raise DataError(
                f"{path}:{line_number}: expected 4 numbers per row of the 4×4 camera-to-world matrix, "
                f"got {len(tokens)}"
            )
        rows.append([parse_number(token, f"{path}:{line_number}", "a matrix entry") for token in tokens])
        row_line = line_number
    if len(rows) != 4:
        raise DataError(
            f"{path}: expected 4 rows of 4 numbers (a 4×4 camera-to-world matrix), got {len(rows)} rows"
        )
    if any(abs(value - expected) > 1e-6 for value, expected in zip(rows[3], (0.0, 0.0, 0.0, 1.0))):
        raise DataError(
            f"{path}:{row_line}: expected the bottom row 0 0 0 1, got {' '.join(f'{v:g}' for v in rows[3])}"
        )
    return rows


def read_depth(path: str | Path) -> np.ndarray:
    """A depth PNG (uint16 millimetres) as an ``(H, W)`` float32 array in metres.

    Invalid pixels, 0 (our synthetic data) and 65535 (holes in the released 7-Scenes), become 0.
    """
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise DataError(f"{path}: cannot read depth image (expected a uint16 PNG in millimetres)")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise DataError(
            f"{path}: expected a single-channel uint16 depth PNG in millimetres, got {depth.dtype} "
            f"with shape {depth.shape}"
        )
    metres = depth.astype(np.float32) / 1000.0
    metres[depth == _INVALID_DEPTH] = 0.0
    return metres
