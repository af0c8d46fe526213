"""Values in the text files of a dataset (pose lists, split files, label rows), read with errors a user can act on.

Every helper raises :class:`~vipr.core.errors.DataError` with a message of the form
``<file>:<line>: <what was expected>, got <what was found>`` (the line where there is one), so
that a user can open the file and fix it. The dataset readers share them (sevenscenes, cambridge,
industry_csv, tum); :mod:`vipr.data.layout` finds the files.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import torch

from vipr.core.errors import DataError
from vipr.data.records import WINDOW_SIZE, Sequence

# Quaternions in label files are written with a few decimals; a norm further than this from 1
# means the row is not a unit quaternion at all (a wrong column, a misread order, a typo).
QUATERNION_NORM_TOLERANCE = 1e-2


def read_list_file(path: Path, what: str) -> list[tuple[int, str]]:
    """The entries of a split file as ``(line number, entry)``, line numbers from 1.

    One entry a line; lines starting with ``#`` are comments; blank lines are ignored;
    surrounding whitespace and Windows line ends (CRLF), as in the released 7-Scenes files,
    are stripped. ``what`` names the file's role for the error message (e.g. "split file").
    """
    text = read_text(path, what)
    entries = []
    for line_number, line in enumerate(text.splitlines(), start=1):
        entry = line.strip()
        if entry and not entry.startswith("#"):
            entries.append((line_number, entry))
    return entries


def read_text(path: Path, what: str) -> str:
    """The text of ``path``; DataError naming ``what`` the file is if it is missing or not text."""
    # No is_file() first: readers call this once per frame, and one system call fewer counts.
    try:
        return path.read_text(encoding="utf-8")
    except (FileNotFoundError, IsADirectoryError):
        raise DataError(f"missing {what} {path}") from None
    except OSError as error:
        raise DataError(f"{path}: cannot read {what} ({error.strerror})") from None
    except UnicodeDecodeError:
        raise DataError(f"{path}: expected a UTF-8 text {what}, got binary data") from None


def parse_number(text: str, where: str, what: str) -> float:
    """``text`` as a finite float; DataError at ``where`` (``file:line``) naming ``what`` it is."""
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{where}: expected a number for {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise DataError(f"{where}: expected a finite number for {what}, got {text!r}")
    return value


def unit_quaternion(w: float, x: float, y: float, z: float, where: str) -> tuple[float, float, float, float]:
    """``(w, x, y, z)`` scaled to unit norm and flipped to the hemisphere ``w >= 0``.

    DataError at ``where`` if the norm is further than :data:`QUATERNION_NORM_TOLERANCE` from 1.
    """
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise DataError(
            f"{where}: expected a unit quaternion (w, x, y, z), got ({w:g}, {x:g}, {y:g}, {z:g}) "
            f"with norm {norm:.4g}"
        )
    sign = -1.0 if w < 0 else 1.0
    return (sign * w / norm, sign * x / norm, sign * y / norm, sign * z / norm)


def check_frame_count(name: str, count: int, source: Path) -> None:
    """DataError unless sequence ``name`` (read from ``source``) can form one window."""
    if count < WINDOW_SIZE:
        raise DataError(
            f"{source}: sequence {name} has {count} frame{'s' if count != 1 else ''}, expected at "
            f"least {WINDOW_SIZE} to form one window of {WINDOW_SIZE} consecutive frames"
        )


def parsed_sequence(source: Path, name: str, *, images: list[Path], positions: list, quaternions: list,
                    timestamps: list[float] | None = None, **fields) -> Sequence:
    """The :class:`~vipr.data.records.Sequence` a reader parsed from ``source``: N images, N
    ``(x, y, z)`` and N ``(w, x, y, z)`` as lists (float64 tensors here), N timestamps in seconds
    or None; ``fields`` are the rest (scene, camera, intrinsics). DataError naming ``source``
    when there are too few frames for one window."""
    check_frame_count(name, len(images), source)

    def column(values: list) -> torch.Tensor:
        return torch.tensor(values, dtype=torch.float64)

    return Sequence(name=name, images=tuple(images), positions=column(positions), quaternions=column(quaternions),
                    timestamps=None if timestamps is None else column(timestamps), **fields)


def natural_key(name: str) -> list:
    """Sort key that orders digit runs by value: ``seq2`` before ``seq10``."""
    # re.split with a group alternates text and digit runs, so the list compares item by item
    # with str against str and int against int.
    return [int(part) if index % 2 else part for index, part in enumerate(re.split(r"(\d+)", name))]
