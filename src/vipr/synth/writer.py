"""Writing the 7-Scenes layout (docs/design.md §3), all or nothing.

``OUT/<scene>/seq-XX/frame-XXXXXX.{color.png, depth.png, pose.txt}``, ``TrainSplit.txt`` and
``TestSplit.txt`` (``sequenceN`` lines), ``intrinsics.json``, ``sequences.json``, and
``OUT/synth.json``. Everything is generated into a temporary sibling folder of OUT and moved into
place with ``os.replace`` at the end (:func:`atomic_folder`), so an interrupted or failed run
leaves no half-written dataset behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import torch

from vipr.core.errors import ViprError
from vipr.core.files import temp_folder_beside

__all__ = [
    "atomic_folder",
    "sequence_folder",
    "write_color",
    "write_depth",
    "write_pose",
    "write_split",
    "write_json",
    "depth_to_millimetres",
]


# What every dataset vipr synth writes has at its top (vipr.synth.generation).
MARKER = "synth.json"


def _check_target(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ViprError(f"output {out} exists and is not a folder; choose another --out")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ViprError(f"output folder {out} already exists and is not empty; pass overwrite=True to replace it")
        if not (out / MARKER).is_file():
            # `vipr synth --out . --overwrite` in a project folder must not delete the project.
            raise ViprError(f"output folder {out} is not empty and holds no {MARKER}: it is not a dataset vipr synth "
                            "wrote, and overwrite replaces only those; choose another --out")


@contextmanager
def atomic_folder(out: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``out``; on success it replaces ``out``.

    Raises ViprError up front when ``out`` exists, is not empty and ``overwrite`` is false. On
    any exception (KeyboardInterrupt included) the temporary folder is removed and ``out`` is
    left as it was.
    """
    out = Path(out).absolute()
    _check_target(out, overwrite)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # a file where a parent folder should be, no permission, a full disk
        raise ViprError(f"output folder {out}: cannot create {out.parent} ({error.strerror}); "
                        "choose another --out") from None
    temporary = temp_folder_beside(out.parent, prefix=f".{out.name}.", suffix=".partial")
    try:
        yield temporary
        _check_target(out, overwrite)  # again: another process may have written it meanwhile
        if out.is_dir():
            # os.replace cannot replace a non-empty folder: move the old one aside first.
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.replace(out, old / out.name)
            os.replace(temporary, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(temporary, out)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise


def sequence_folder(scene_folder: Path, number: int) -> Path:
    """``scene_folder/seq-XX`` for sequence ``number`` (1-based, 7-Scenes convention), created."""
    folder = scene_folder / f"seq-{number:02d}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _frame_path(folder: Path, index: int, suffix: str) -> Path:
    return folder / f"frame-{index:06d}.{suffix}"


def write_color(folder: Path, index: int, rgb: torch.Tensor) -> Path:
    """Write ``rgb (3, H, W)`` uint8 as ``frame-XXXXXX.color.png`` (OpenCV wants BGR)."""
    path = _frame_path(folder, index, "color.png")
    bgr = np.ascontiguousarray(rgb.permute(1, 2, 0).numpy()[..., ::-1])
    if not cv2.imwrite(str(path), bgr):
        raise ViprError(f"could not write {path}")
    return path


def depth_to_millimetres(depth: torch.Tensor) -> torch.Tensor:
    """uint16 millimetres from metres; 0 stays 0 (invalid), depths beyond 65.535 m become 0."""
    millimetres = (depth.to(torch.float64) * 1000.0).round()
    millimetres = torch.where((millimetres > 65535) | (depth <= 0), torch.zeros_like(millimetres), millimetres)
    return millimetres.to(torch.int32)


def write_depth(folder: Path, index: int, depth: torch.Tensor) -> Path:
    """Write z-depth ``(H, W)`` metres as ``frame-XXXXXX.depth.png``, uint16 millimetres, 0 invalid."""
    path = _frame_path(folder, index, "depth.png")
    millimetres = depth_to_millimetres(depth).numpy().astype(np.uint16)
    if not cv2.imwrite(str(path), millimetres):
        raise ViprError(f"could not write {path}")
    return path


def write_pose(folder: Path, index: int, pose: torch.Tensor) -> Path:
    """Write a camera-to-world ``pose (4, 4)`` as ``frame-XXXXXX.pose.txt``, 4 lines of 4 numbers."""
    path = _frame_path(folder, index, "pose.txt")
    rows = pose.to(torch.float64).tolist()
    path.write_text("".join(" ".join(f"{value:.9f}" for value in row) + "\n" for row in rows))
    return path


def write_split(scene_folder: Path, name: str, numbers: list[int]) -> Path:
    """Write ``TrainSplit.txt`` / ``TestSplit.txt``: one ``sequenceN`` line per sequence number."""
    path = scene_folder / name
    path.write_text("".join(f"sequence{number}\n" for number in numbers))
    return path


def write_json(path: Path, value) -> Path:
    """Write ``value`` as indented JSON with sorted keys (stable bytes for the same content)."""
    path.write_text(json.dumps(value, indent=2, sort_keys=True) + "\n")
    return path
