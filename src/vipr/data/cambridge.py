"""Reader for Cambridge Landmarks (PoseNet, Kendall et al. 2015; docs/design.md §3.2).

Layout under ``ROOT`` (one landmark, e.g. ``KingsCollege/``)::

    ROOT/dataset_train.txt, dataset_test.txt   3 header lines, then one frame a line:
                                               seqN/frameXXXXX.png X Y Z W P Q R
    ROOT/seqN/frameXXXXX.png                   the images the lines name

``X Y Z`` is the camera centre in the landmark's world frame (metres, from the SfM
reconstruction). ``W P Q R`` is a quaternion, w first, of the *world-to-camera* rotation; our
convention is camera-to-world, so the reader takes its conjugate (the inverse of a unit
quaternion), then normalises it and flips it to w >= 0. ``ROOT`` may also hold several landmark
folders (pass ``scenes`` or let the reader find every folder with a dataset file).

Rows are grouped by their folder (``seqN``) into one camera stream each, and each stream is
sorted by frame name (digit runs by value). The images are only checked to exist, from one
listing per folder. The dataset has no intrinsics (each image has its own in the SfM model), so
``Sequence.intrinsics`` is None.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

from vipr.data.fields import natural_key, parse_number, parsed_sequence, read_text, unit_quaternion
from vipr.data.layout import Split, split_file_scenes
from vipr.data.records import Sequence
from vipr.core.errors import DataError

__all__ = ["read_cambridge", "SPLIT_FILES"]

SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
HEADER_LINES = 3
CAMERA = "cam0"
_ROW_FORMAT = "'seqN/frameXXXXX.png X Y Z W P Q R'"


def read_cambridge(root: str | Path, split: Split, scenes: list[str] | None = None) -> list[Sequence]:
    """Read the ``split`` frames of Cambridge Landmarks under ``root``.

    Args:
        root: a landmark folder holding ``dataset_<split>.txt``, or a folder of landmark folders.
        split: ``"train"`` or ``"test"``.
        scenes: landmark folder names under ``root``; None reads ``root`` itself where it is a
            landmark, else every sub-folder that is one.

    Returns:
        One :class:`Sequence` per ``seqN`` folder, named ``"<landmark>/seqN"``, with ``(N, 3)``
        camera centres and ``(N, 4)`` camera-to-world quaternions (w, x, y, z), w >= 0, float64.
    """
    folders = split_file_scenes(root, split, scenes, SPLIT_FILES)
    return [sequence for scene, folder in folders for sequence in _read_scene(scene, folder, split)]


def _parse_row(tokens: list[str], where: str, line_number: int, first_line: dict[str, int],
               listings: dict[str, set[str]], folder: Path) -> tuple[str, tuple[str, tuple, tuple]]:
    """One ``ImageFile X Y Z W P Q R`` row: its sequence folder and (frame, centre, camera-to-world q)."""
    if len(tokens) != 8:
        raise DataError(f"{where}: expected 8 values {_ROW_FORMAT}, got {len(tokens)}")
    image = PurePosixPath(tokens[0])
    if len(image.parts) != 2:
        raise DataError(f"{where}: expected an image path like 'seq1/frame00001.png', got {tokens[0]!r}")
    sequence_folder, frame = image.parts
    if tokens[0] in first_line:
        raise DataError(f"{where}: image {tokens[0]} is listed a second time (first on line {first_line[tokens[0]]})")
    first_line[tokens[0]] = line_number
    if sequence_folder not in listings:
        listings[sequence_folder] = _list_folder(folder / sequence_folder)
    if frame not in listings[sequence_folder]:
        raise DataError(f"{where}: missing image {folder / sequence_folder / frame}")
    x, y, z, w, p, q, r = (parse_number(token, where, name) for token, name in zip(tokens[1:], "XYZWPQR"))
    # The file's quaternion rotates world into camera coordinates; its conjugate is the
    # camera-to-world rotation of our convention (docs/design.md §2). Conjugation keeps w, so the
    # hemisphere w >= 0 carries over.
    w, p, q, r = unit_quaternion(w, p, q, r, where)
    return sequence_folder, (frame, (x, y, z), (w, -p, -q, -r))


def _read_scene(scene: str, folder: Path, split: Split) -> list[Sequence]:
    path = folder / SPLIT_FILES[split]
    lines = read_text(path, "split file").splitlines()
    if len(lines) < HEADER_LINES:
        raise DataError(f"{path}: expected {HEADER_LINES} header lines, got a file of {len(lines)} lines")
    for line_number, line in enumerate(lines[:HEADER_LINES], start=1):
        if _is_data_row(line):
            raise DataError(
                f"{path}:{line_number}: expected {HEADER_LINES} header lines before the first "
                f"{_ROW_FORMAT} row, got a data row"
            )

    # folder name -> [(frame name, camera centre, camera-to-world quaternion)]
    rows: dict[str, list[tuple[str, tuple, tuple]]] = {}
    listings: dict[str, set[str]] = {}
    first_line: dict[str, int] = {}
    # Every row is read, so that one error lists every bad row of the file.
    problems: list[str] = []
    for line_number, line in enumerate(lines[HEADER_LINES:], start=HEADER_LINES + 1):
        tokens = line.split()
        if not tokens:
            continue
        try:
            sequence_folder, row = _parse_row(tokens, f"{path}:{line_number}", line_number, first_line, listings,
                                              folder)
        except DataError as error:
            problems.append(str(error))
            continue
        rows.setdefault(sequence_folder, []).append(row)
    if problems:
        raise DataError("\n".join(problems))

    if not rows:
        raise DataError(
            f"{path}: no frames listed (expected {_ROW_FORMAT} lines after the {HEADER_LINES} header lines)"
        )

    sequences = []
    for sequence_folder in sorted(rows, key=natural_key):
        frames = sorted(rows[sequence_folder], key=lambda row: natural_key(row[0]))
        sequences.append(parsed_sequence(
            path, f"{scene}/{sequence_folder}", scene=scene, camera=CAMERA,
            images=[folder / sequence_folder / frame for frame, _, _ in frames],
            positions=[position for _, position, _ in frames], quaternions=[quaternion for _, _, quaternion in frames]))
    return sequences


def _list_folder(folder: Path) -> set[str]:
    """The file names in ``folder``; empty where it does not exist (each image is then missing)."""
    if not folder.is_dir():
        return set()
    with os.scandir(folder) as listing:
        return {item.name for item in listing}


def _is_data_row(line: str) -> bool:
    """Whether ``line`` reads as a frame row, i.e. a file without its header lines."""
    tokens = line.split()
    if len(tokens) != 8:
        return False
    try:
        [float(token) for token in tokens[1:]]
    except ValueError:
        return False
    return True
