"""Where a dataset's scenes, splits and sequence folders are on disk, shared by the dataset readers.

Errors are :class:`~vipr.core.errors.DataError` lines naming the folder or split file and what
was expected there; :mod:`vipr.data.fields` reads the values inside the files.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

from vipr.core.errors import DataError
from vipr.data.fields import natural_key, read_list_file

Split = Literal["train", "test"]


SPLITS: tuple[str, ...] = ("train", "test")


def check_split(split: str) -> None:
    """Raise DataError unless ``split`` is ``"train"`` or ``"test"``."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")


def check_root(root: str | Path) -> Path:
    """``root`` as a Path; DataError if it is not an existing folder."""
    root = Path(root)
    if not root.exists():
        raise DataError(f"dataset root {root} does not exist")
    if not root.is_dir():
        raise DataError(f"dataset root {root} is not a folder")
    return root


def scene_folders(
    root: Path, scenes: list[str] | None, is_scene: Callable[[Path], bool], expected: str
) -> list[tuple[str, Path]]:
    """The ``(scene name, folder)`` pairs to read under ``root``.

    With ``scenes`` given: ``root/<scene>`` for each, in the given order. Without: ``root``
    itself where it is one scene (``is_scene(root)``), else every sub-folder that is one, in
    natural order. ``expected`` says what a scene folder holds, for the error messages.
    """
    if scenes is not None:
        if isinstance(scenes, str):
            raise DataError(f"scenes must be a list of scene names, got the string {scenes!r}")
        if len(scenes) == 0:
            raise DataError(f"no scenes given under {root}; pass None to read every scene")
        if len(set(scenes)) != len(scenes):
            raise DataError(f"scenes {list(scenes)} name a scene more than once")
        pairs = []
        for scene in scenes:
            folder = root / scene
            if not folder.is_dir():
                raise DataError(
                    f"missing scene {scene!r}: {folder} is not a folder (expected one holding {expected})"
                )
            pairs.append((scene, folder))
        return pairs
    if is_scene(root):
        return [(root.resolve().name, root)]
    folders = sorted(
        (folder for folder in root.iterdir() if folder.is_dir() and not folder.name.startswith(".")),
        key=lambda folder: natural_key(folder.name),
    )
    pairs = [(folder.name, folder) for folder in folders if is_scene(folder)]
    if not pairs:
        raise DataError(f"{root}: no scenes found (expected {root} or its sub-folders to hold {expected})")
    return pairs


def split_file_scenes(root: str | Path, split: str, scenes: list[str] | None,
                      split_files: dict[str, str]) -> list[tuple[str, Path]]:
    """The checked root's ``(scene name, folder)`` pairs, a scene being a folder that holds one of ``split_files``."""
    root = check_root(root)
    check_split(split)
    expected = " and ".join(split_files.values())
    return scene_folders(root, scenes, lambda folder: any((folder / name).is_file() for name in split_files.values()),
                         expected=expected)


#: The split files of the folder-per-sequence layouts (CSV, TUM): sequence folder names, one a line.
SEQUENCE_SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}


def holds_sequences(folder: Path, marker: str) -> bool:
    """Whether ``folder`` is a dataset folder of a folder-per-sequence layout: it has split files
    or sequence folders holding the ``marker`` file (``poses.csv``, ``groundtruth.txt``)."""
    return any((folder / name).is_file() for name in SEQUENCE_SPLIT_FILES.values()) or any(
        (child / marker).is_file() for child in folder.iterdir() if child.is_dir()
    )


def sequence_folder_scenes(root: str | Path, split: str, scenes: list[str] | None,
                           marker: str) -> list[tuple[str, Path, list[Path]]]:
    """The checked root's scenes of a folder-per-sequence layout (CSV, TUM), each as
    ``(scene name, folder, the split's sequence folders)``; a sequence folder holds ``marker``."""
    root = check_root(root)
    check_split(split)
    pairs = scene_folders(root, scenes, lambda folder: holds_sequences(folder, marker),
                          expected=f"<sequence>/{marker} folders")
    return [(scene, folder, split_sequence_folders(folder, split, marker)) for scene, folder in pairs]


def split_sequence_folders(folder: Path, split: Split, marker: str) -> list[Path]:
    """The sequence folders of ``split`` under one dataset folder of a folder-per-sequence layout.

    With split files, the folders ``TrainSplit.txt`` / ``TestSplit.txt`` list (each must hold
    ``marker``, none twice); without them every sub-folder holding ``marker``, in natural order,
    for either split.
    """
    if not any((folder / name).is_file() for name in SEQUENCE_SPLIT_FILES.values()):
        found = sorted((child for child in folder.iterdir() if (child / marker).is_file()),
                       key=lambda child: natural_key(child.name))
        if not found:
            raise DataError(f"{folder}: no sequence folders with a {marker} found")
        return found

    split_path = folder / SEQUENCE_SPLIT_FILES[split]
    entries = read_list_file(split_path, "split file")
    if not entries:
        raise DataError(f"{split_path}: no sequences listed (expected sequence folder names, one a line)")
    found = []
    for line_number, entry in entries:
        sequence = folder / entry
        if not sequence.is_dir():
            raise DataError(f"{split_path}:{line_number}: lists {entry!r}, but {sequence} does not exist")
        if not (sequence / marker).is_file():
            raise DataError(f"{split_path}:{line_number}: lists {entry!r}, but {sequence / marker} does not exist")
        if sequence in found:
            raise DataError(f"{split_path}:{line_number}: lists {entry!r} a second time")
        found.append(sequence)
    return found
