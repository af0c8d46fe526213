"""Reader for the Industry-style CSV layout (images + labels p, q; docs/design.md §3.3).

Layout under ``ROOT``::

    ROOT/<sequence>/images/*.png|jpg     the images, one flat folder per recording
    ROOT/<sequence>/poses.csv            header image,x,y,z,qw,qx,qy,qz (+ optional timestamp,
                                         camera), then one row per image
    ROOT/TrainSplit.txt, TestSplit.txt   optional: sequence folder names, one a line ("#" lines
                                         are comments, blank lines are ignored)

Columns are found by header name, in any order; other names are an error. ``image`` is a file
name inside ``images/``; ``x, y, z`` the camera centre in metres and ``qw, qx, qy, qz`` the
camera-to-world quaternion, w first (normalised on reading; a norm further than 0.01 from 1 is a
malformed row; flipped to w >= 0). ``timestamp`` is in seconds. Every image in ``images/`` needs
a row and every row its image.

Streams: without a ``camera`` column a recording is one camera stream (``"cam0"``), named
``"<scene>/<sequence>"``; with it, each camera is its own stream, named
``"<scene>/<sequence>/<camera>"``. Frames are in ``timestamp`` order where that column is given,
else in file order. ``<scene>`` is the name of ``ROOT`` (or of each folder in ``scenes``).

Split selection: where ``ROOT`` has TrainSplit.txt or TestSplit.txt, the file of the requested
split lists the sequences to read (it must then exist and list at least one). Where ``ROOT`` has
neither, every sequence folder (a folder with a poses.csv) is read, whatever the split: such a
root holds one split only, e.g. ``industry/train`` and ``industry/test``.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from vipr.core.errors import DataError
from vipr.data.fields import natural_key, parse_number, parsed_sequence, unit_quaternion
from vipr.data.layout import SEQUENCE_SPLIT_FILES, Split, sequence_folder_scenes
from vipr.data.records import Sequence

__all__ = ["read_industry_csv", "REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "SPLIT_FILES"]

REQUIRED_COLUMNS = ("image", "x", "y", "z", "qw", "qx", "qy", "qz")
OPTIONAL_COLUMNS = ("timestamp", "camera")
SPLIT_FILES = SEQUENCE_SPLIT_FILES
POSES_FILE = "poses.csv"
IMAGES_FOLDER = "images"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEFAULT_CAMERA = "cam0"


def read_industry_csv(root: str | Path, split: Split, scenes: list[str] | None = None) -> list[Sequence]:
    """Read the ``split`` sequences of the CSV layout under ``root``.

    Args:
        root: the folder holding the sequence folders (and the optional split files).
        split: ``"train"`` or ``"test"``.
        scenes: folder names under ``root``, each laid out like a ``root``; None reads ``root``
            itself where it holds sequence folders, else every sub-folder that does.

    Returns:
        One :class:`Sequence` per recording and camera, with ``(N, 3)`` camera centres,
        ``(N, 4)`` camera-to-world quaternions (w, x, y, z), w >= 0, float64, and ``(N,)``
        timestamps where the file has them.
    """
    sequences = []
    for scene, _, sequence_folders in sequence_folder_scenes(root, split, scenes, POSES_FILE):
        for sequence_folder in sequence_folders:
            sequences.extend(_read_recording(scene, sequence_folder))
    return sequences


def _read_recording(scene: str, folder: Path) -> list[Sequence]:
    """The camera streams of one recording folder, cameras in natural order."""
    csv_path = folder / POSES_FILE
    images_folder = folder / IMAGES_FOLDER
    if not images_folder.is_dir():
        raise DataError(f"{csv_path}: missing image folder {images_folder}")
    # One listing per recording: existence checks come from it, not one stat per image.
    with os.scandir(images_folder) as listing:
        file_names = {item.name for item in listing}

    try:
        with csv_path.open(newline="", encoding="utf-8") as file:
            reader = csv.reader(file)
            columns, rows = _read_rows(csv_path, reader, file_names)
    except UnicodeDecodeError:
        raise DataError(f"{csv_path}: expected a UTF-8 text CSV file, got binary data") from None
    except csv.Error as error:
        raise DataError(f"{csv_path}:{reader.line_num}: malformed CSV ({error})") from None

    listed = {row["image"] for row in rows}
    image_names = {name for name in file_names if name.lower().endswith(IMAGE_SUFFIXES)}
    unlisted = sorted(image_names - listed, key=natural_key)
    if unlisted:
        raise DataError(f"{images_folder / unlisted[0]}: image has no row in {csv_path}")

    streams: dict[str, list[dict]] = {}
    for row in rows:
        streams.setdefault(row["camera"], []).append(row)

    sequences = []
    for camera in sorted(streams, key=natural_key):
        frames = streams[camera]
        if "timestamp" in columns:
            # sorted() is stable: rows with equal timestamps keep their file order.
            frames = sorted(frames, key=lambda row: row["timestamp"])
        name = f"{scene}/{folder.name}/{camera}" if "camera" in columns else f"{scene}/{folder.name}"
        sequences.append(parsed_sequence(
            csv_path, name, scene=scene, camera=camera, images=[images_folder / row["image"] for row in frames],
            positions=[row["position"] for row in frames], quaternions=[row["quaternion"] for row in frames],
            timestamps=[row["timestamp"] for row in frames] if "timestamp" in columns else None))
    return sequences


def _read_rows(csv_path: Path, reader, file_names: set[str]) -> tuple[list[str], list[dict]]:
    """The header's column names and the parsed rows of one poses.csv, in file order.

    Each row is ``{"image": name, "position": (x, y, z), "quaternion": (w, x, y, z) unit, w >= 0,
    "timestamp": float | None, "camera": str}``. ``file_names`` are those in the images folder.
    """
    expected = f"{','.join(REQUIRED_COLUMNS)} (optionally also {', '.join(OPTIONAL_COLUMNS)})"
    header = next(reader, None)
    if header is None:
        raise DataError(f"{csv_path}: empty file, expected the header {expected}")
    columns = [column.strip() for column in header]
    for column in columns:
        if column not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            raise DataError(f"{csv_path}:1: unknown column {column!r} in the header, expected {expected}")
        if columns.count(column) > 1:
            raise DataError(f"{csv_path}:1: column {column!r} appears twice in the header")
    missing = [column for column in REQUIRED_COLUMNS if column not in columns]
    if missing:
        raise DataError(
            f"{csv_path}:1: header lacks column{'s' if len(missing) > 1 else ''} {', '.join(missing)}, "
            f"expected {expected}"
        )
    index = {column: position for position, column in enumerate(columns)}

    rows: list[dict] = []
    first_line: dict[str, int] = {}
    # Every row is read, so that one error lists every bad row of the file.
    problems: list[str] = []
    for cells in reader:
        if not any(cell.strip() for cell in cells):
            continue
        try:
            rows.append(_parse_row(cells, columns, index, f"{csv_path}:{reader.line_num}", reader.line_num,
                                   first_line, file_names, csv_path))
        except DataError as error:
            problems.append(str(error))
    if problems:
        raise DataError("\n".join(problems))
    if not rows:
        raise DataError(f"{csv_path}: no rows after the header")
    return columns, rows


def _parse_row(cells: list[str], columns: list[str], index: dict[str, int], where: str, line_number: int,
               first_line: dict[str, int], file_names: set[str], csv_path: Path) -> dict:
    """One row of a poses.csv (see :func:`_read_rows`); a DataError naming ``where`` if it is bad."""
    if len(cells) != len(columns):
        raise DataError(f"{where}: expected {len(columns)} values ({','.join(columns)}), got {len(cells)}")
    cells = [cell.strip() for cell in cells]
    image = cells[index["image"]]
    if not image:
        raise DataError(f"{where}: column image is empty, expected an image file name")
    if image in first_line:
        raise DataError(f"{where}: image {image} is listed a second time (first on line {first_line[image]})")
    first_line[image] = line_number
    if image not in file_names:
        raise DataError(f"{where}: missing image {csv_path.parent / IMAGES_FOLDER / image}")
    number = {
        column: parse_number(cells[index[column]], where, f"column {column}")
        for column in REQUIRED_COLUMNS[1:] + ("timestamp",)
        if column in index
    }
    camera = cells[index["camera"]] if "camera" in index else DEFAULT_CAMERA
    if not camera:
        raise DataError(f"{where}: column camera is empty, expected a camera name")
    return {
        "image": image,
        "position": (number["x"], number["y"], number["z"]),
        "quaternion": unit_quaternion(number["qw"], number["qx"], number["qy"], number["qz"], where),
        "timestamp": number.get("timestamp"),
        "camera": camera,
    }
