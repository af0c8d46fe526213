"""The dataset format registry: one name per on-disk format of docs/design.md §3.

``read_sequences(root, format, split)`` is what the DataModule and the command line call
(``--dataset.root``, ``--dataset.format``); each format's reader lives in its own module and returns
the same :class:`~vipr.data.records.Sequence` records (camera-to-world poses, camera centres in
metres, unit quaternions (w, x, y, z) with w >= 0, one record per camera stream), ready for
:func:`~vipr.data.records.make_windows`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

from vipr.data.layout import Split, check_split
from vipr.data.cambridge import read_cambridge
from vipr.data.industry_csv import read_industry_csv
from vipr.data.records import Sequence
from vipr.data.rosbag import read_rosbag
from vipr.data.sevenscenes import read_seven_scenes
from vipr.data.tum import read_tum
from vipr.core.errors import DataError

__all__ = ["read_sequences", "FORMATS", "Format"]

Format = Literal["7scenes", "cambridge", "csv", "tum", "rosbag"]

# Each reader takes (root, split, scenes) and returns one Sequence per camera stream.
_READERS: dict[str, Callable[[Path, Split, list[str] | None], list[Sequence]]] = {
    "7scenes": read_seven_scenes,
    "cambridge": read_cambridge,
    "csv": read_industry_csv,
    "tum": read_tum,
    "rosbag": read_rosbag,
}
FORMATS: tuple[str, ...] = tuple(_READERS)


def read_sequences(
    root: str | Path, format: Format, split: Split, scenes: list[str] | None = None
) -> list[Sequence]:
    """Read the ``split`` camera streams of the dataset at ``root`` in ``format``.

    Args:
        root: the dataset folder.
        format: ``"7scenes"`` (also the synthetic data), ``"cambridge"``, ``"csv"``, ``"tum"`` or
            ``"rosbag"`` (ROS 1/2 bags described by ``ROOT/rosbag.yaml``).
        split: ``"train"`` or ``"test"``.
        scenes: scene folders under ``root`` to read (7-Scenes scenes, Cambridge landmarks, CSV
            or TUM dataset folders); None reads all (or ``root`` itself where it is one scene).

    Returns:
        One :class:`Sequence` per camera stream, frames in temporal order.

    Raises:
        DataError: an unknown format or split, or a dataset that is missing or malformed.
    """
    reader = _READERS.get(format)
    if reader is None:
        raise DataError(f"unknown dataset format {format!r}; expected one of {', '.join(FORMATS)}")
    check_split(split)
    return reader(Path(root), split, scenes)
