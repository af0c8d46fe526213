"""Reader for TUM trajectories beside image folders (what SLAM and motion-capture tools export).

Layout under ``ROOT`` (a TUM RGB-D sequence such as ``rgbd_dataset_freiburg1_xyz/`` is one
``<sequence>`` folder as it is downloaded)::

    ROOT/<sequence>/groundtruth.txt      TUM trajectory: "timestamp tx ty tz qx qy qz qw" lines
    ROOT/<sequence>/rgb/<time>.png|jpg   the images, named by their timestamp
    ROOT/TrainSplit.txt, TestSplit.txt   optional: sequence folder names, one a line ("#" lines
                                         are comments, blank lines are ignored)
    ROOT/tum.yaml                        optional: "tolerance_s: 0.02" (see below)
    ROOT/intrinsics.json                 optional {"fx", "fy", "cx", "cy", "width", "height"}

Trajectory lines are whitespace separated; ``#`` lines are comments and blank lines are ignored.
``timestamp`` is in seconds, ``tx ty tz`` the camera centre in metres and ``qx qy qz qw`` the
camera-to-world quaternion, **w last** as TUM writes it; the reader reorders it to our (w, x, y,
z), normalises it (a norm further than 0.01 from 1 is a malformed line) and flips it to w >= 0.
Every bad line of a file is listed in one error, with its line number. The poses must be those
of the camera, in the camera axes of docs/design.md §2 (x right, y down, z forward): a tool that
tracks a marker body or an IMU (EuRoC's ground truth) needs its camera extrinsics applied first.

Image names are timestamps: seconds with a decimal point (``1305031102.175304.png``, as TUM
RGB-D names them) or integer nanoseconds (``1403636579763555584.png``, as EuRoC and ROS
exports do). Other files in ``rgb/`` (not .png/.jpg/.jpeg, or hidden) are ignored; an image
whose name is neither form is an error. Both sides are compared in integer nanoseconds, so
nothing is lost to float rounding.

Matching: each image takes the pose whose timestamp is nearest to its own, if that pose is at
most the tolerance away (default 20 ms, as TUM's ``associate.py``; several images may take the
same pose). An image without a pose within the tolerance is

* left out when it lies before the trajectory's first pose or after its last (a camera that
  records a little longer than the motion capture, as is usual);
* an error when it lies between two poses (a drop-out in the trajectory): every such image is
  listed with the distance to its nearest pose.

The tolerance is a property of a recording setup, not of a run, so it lives with the data: an
optional ``ROOT/tum.yaml`` holding ``tolerance_s: <seconds>`` (>= 0) applies to every sequence
of that dataset folder (the reader's signature, shared by every format, takes no options).

Streams: each sequence folder is one camera stream (``"cam0"``), named ``"<scene>/<sequence>"``,
frames in image-timestamp order; ``Sequence.timestamps`` are the images' own timestamps (seconds),
so that the start-up frame-gap check (:func:`vipr.data.validation.timestamp_gaps`) sees the
camera's timing. ``<scene>`` is the name of ``ROOT`` (or of each folder in ``scenes``).
``intrinsics.json`` gives ``Sequence.intrinsics`` of every sequence of ``ROOT``; without it they
are None. Depth images (TUM RGB-D's ``depth/``, scaled 1/5000 m) are not read.

Split selection is that of the CSV layout: where ``ROOT`` has TrainSplit.txt or TestSplit.txt,
the file of the requested split lists the sequences to read (it must then exist and list at
least one). Where ``ROOT`` has neither, every sequence folder (a folder with a groundtruth.txt)
is read, whatever the split: such a root holds one split only.
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import re
from decimal import Decimal
from pathlib import Path

import yaml

from vipr.core.errors import DataError
from vipr.data.fields import natural_key, parse_number, parsed_sequence, read_text, unit_quaternion
from vipr.data.layout import SEQUENCE_SPLIT_FILES, Split, sequence_folder_scenes
from vipr.core.camera import Intrinsics
from vipr.data.records import Sequence

__all__ = ["DEFAULT_TOLERANCE_S", "SPLIT_FILES", "image_timestamp", "nearest", "read_trajectory", "read_tum"]

SPLIT_FILES = SEQUENCE_SPLIT_FILES
TRAJECTORY_FILE = "groundtruth.txt"
IMAGES_FOLDER = "rgb"
SETTINGS_FILE = "tum.yaml"
INTRINSICS_FILE = "intrinsics.json"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
CAMERA = "cam0"
#: Largest image-to-pose time difference accepted, in seconds (TUM's associate.py default).
DEFAULT_TOLERANCE_S = 0.02

_LINE_FORMAT = "'timestamp tx ty tz qx qy qz qw'"
_SECONDS_NAME = re.compile(r"\d+\.\d+")
_NANOSECONDS_NAME = re.compile(r"\d+")
_NS_PER_S = 1_000_000_000

logger = logging.getLogger(__name__)


def read_tum(root: str | Path, split: Split, scenes: list[str] | None = None) -> list[Sequence]:
    """Read the ``split`` sequences of the TUM layout under ``root`` (see the module docstring).

    Args:
        root: the folder holding the sequence folders (and the optional split files, tum.yaml,
            intrinsics.json).
        split: ``"train"`` or ``"test"``.
        scenes: folder names under ``root``, each laid out like a ``root``; None reads ``root``
            itself where it holds sequence folders, else every sub-folder that does.

    Returns:
        One :class:`Sequence` per sequence folder, with ``(N, 3)`` camera centres, ``(N, 4)``
        camera-to-world quaternions (w, x, y, z), w >= 0, and ``(N,)`` image timestamps in
        seconds, all float64.
    """
    sequences = []
    for scene, folder, sequence_folders in sequence_folder_scenes(root, split, scenes, TRAJECTORY_FILE):
        tolerance_ns = _read_tolerance(folder / SETTINGS_FILE)
        intrinsics_path = folder / INTRINSICS_FILE
        intrinsics = Intrinsics.from_json(intrinsics_path) if intrinsics_path.is_file() else None
        for sequence_folder in sequence_folders:
            sequences.append(_read_sequence(scene, sequence_folder, tolerance_ns, intrinsics))
    return sequences


def read_trajectory(path: Path) -> list[tuple[int, int, tuple, tuple]]:
    """The poses of a TUM file as ``(line number, timestamp ns, (x, y, z), (w, x, y, z))``, in time order.

    The quaternion is normalised and flipped to w >= 0. Raises one DataError listing every bad
    line (``<path>:<line>: …``), or naming the file when it holds no pose.
    """
    poses = []
    first_line: dict[int, int] = {}
    # Every line is read, so that one error lists every bad line of the file.
    problems: list[str] = []
    for line_number, line in enumerate(read_text(path, "trajectory file").splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        where = f"{path}:{line_number}"
        try:
            pose = _parse_line(tokens, where)
            if pose[0] in first_line:
                raise DataError(f"{where}: timestamp {tokens[0]} appears a second time "
                                f"(first on line {first_line[pose[0]]})")
        except DataError as error:
            problems.append(str(error))
            continue
        first_line[pose[0]] = line_number
        poses.append((line_number, *pose))
    if problems:
        raise DataError("\n".join(problems))
    if not poses:
        raise DataError(f"{path}: no poses (expected {_LINE_FORMAT} lines)")
    # Exporters write time order; sorting makes a file concatenated out of order read the same.
    return sorted(poses, key=lambda pose: pose[1])


def image_timestamp(name: str) -> int | None:
    """The timestamp in nanoseconds of an image named ``<seconds>.<fraction>.png`` or ``<ns>.png``; None otherwise."""
    stem = name.rsplit(".", 1)[0]
    if _SECONDS_NAME.fullmatch(stem):
        return _nanoseconds(stem)
    if _NANOSECONDS_NAME.fullmatch(stem):
        return int(stem)
    return None


def _parse_line(tokens: list[str], where: str) -> tuple[int, tuple, tuple]:
    """One trajectory line: (timestamp ns, camera centre, camera-to-world (w, x, y, z))."""
    if len(tokens) != 8:
        hint = " (TUM files separate values by whitespace, not commas)" if "," in " ".join(tokens) else ""
        raise DataError(f"{where}: expected 8 values {_LINE_FORMAT}, got {len(tokens)}{hint}")
    # The timestamp is checked as a number here; its exact value comes from the text.
    parse_number(tokens[0], where, "timestamp")
    x, y, z, qx, qy, qz, qw = (
        parse_number(token, where, name) for token, name in zip(tokens[1:], ("tx", "ty", "tz", "qx", "qy", "qz", "qw"))
    )
    # TUM writes the quaternion w last; ours is (w, x, y, z).
    return _nanoseconds(tokens[0]), (x, y, z), unit_quaternion(qw, qx, qy, qz, where)


def _nanoseconds(seconds: str) -> int:
    """Decimal seconds text (already checked to be a finite number) as integer nanoseconds, exactly."""
    return int(Decimal(seconds).scaleb(9).to_integral_value())


def _read_tolerance(path: Path) -> int:
    """The matching tolerance of a dataset folder in nanoseconds, from ``tum.yaml`` where it exists."""
    if not path.is_file():
        return round(DEFAULT_TOLERANCE_S * _NS_PER_S)
    try:
        values = yaml.safe_load(read_text(path, "settings file"))
    except yaml.YAMLError as error:
        raise DataError(f"{path}: not valid YAML ({error})".replace("\n", " ")) from None
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise DataError(f"{path}: expected a mapping like 'tolerance_s: {DEFAULT_TOLERANCE_S}', "
                        f"got {type(values).__name__}")
    unknown = sorted(str(key) for key in values if key != "tolerance_s")
    if unknown:
        raise DataError(f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
                        "expected only tolerance_s")
    tolerance = values.get("tolerance_s", DEFAULT_TOLERANCE_S)
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not 0 <= tolerance < math.inf:
        raise DataError(f"{path}: tolerance_s must be a number of seconds >= 0, got {tolerance!r}")
    return round(tolerance * _NS_PER_S)


def _read_images(folder: Path) -> list[tuple[int, Path]]:
    """The ``(timestamp ns, path)`` of every image in ``folder``, in time order; one DataError for all bad names."""
    # One listing per sequence: no stat per image.
    with os.scandir(folder) as listing:
        names = [item.name for item in listing
                 if not item.name.startswith(".") and item.name.lower().endswith(IMAGE_SUFFIXES)]
    images: dict[int, Path] = {}
    problems = []
    for name in sorted(names, key=natural_key):
        stamp = image_timestamp(name)
        if stamp is None:
            problems.append(f"{folder / name}: expected an image named by its timestamp, in seconds "
                            "(1305031102.175304.png) or nanoseconds (1403636579763555584.png)")
        elif stamp in images:
            problems.append(f"{folder / name}: same timestamp as {images[stamp]}")
        else:
            images[stamp] = folder / name
    if problems:
        raise DataError("\n".join(problems))
    return sorted(images.items())


def nearest(times: list[int], stamp: int) -> int:
    """Index of the time in ``times`` (sorted, not empty) nearest to ``stamp`` (the bag reader pairs this way too)."""
    index = bisect.bisect_left(times, stamp)
    return min((i for i in (index - 1, index) if 0 <= i < len(times)), key=lambda i: abs(times[i] - stamp))


def _read_sequence(scene: str, folder: Path, tolerance_ns: int, intrinsics: Intrinsics | None) -> Sequence:
    trajectory_path = folder / TRAJECTORY_FILE
    images_folder = folder / IMAGES_FOLDER
    if not images_folder.is_dir():
        raise DataError(f"{trajectory_path}: missing image folder {images_folder}")
    # Images are read even when the trajectory is bad, so that one error lists both files' problems.
    problems = []
    try:
        poses = read_trajectory(trajectory_path)
    except DataError as error:
        problems.append(str(error))
        poses = []
    try:
        images = _read_images(images_folder)
    except DataError as error:
        problems.append(str(error))
        images = []
    if problems:
        raise DataError("\n".join(problems))
    if not images:
        raise DataError(f"{images_folder}: no images ({', '.join(IMAGE_SUFFIXES)} named by their timestamp)")

    times = [pose[1] for pose in poses]
    first, last = times[0], times[-1]
    frames: list[tuple[int, Path, tuple]] = []  # (image ns, image, pose)
    before = after = 0
    for stamp, image in images:
        closest = nearest(times, stamp)
        distance = abs(times[closest] - stamp)
        if distance <= tolerance_ns:
            frames.append((stamp, image, poses[closest]))
        elif stamp < first:
            before += 1
        elif stamp > last:
            after += 1
        else:
            problems.append(
                f"{image}: no pose within {tolerance_ns / _NS_PER_S:g} s in {trajectory_path}; the nearest "
                f"(line {poses[closest][0]}) is {distance / _NS_PER_S:.3f} s away "
                f"(raise tolerance_s in {folder.parent / SETTINGS_FILE} or remove the image)"
            )
    if problems:
        raise DataError("\n".join(problems))
    if not frames:
        raise DataError(
            f"{images_folder}: no image lies within the time span of {trajectory_path} "
            f"({first / _NS_PER_S:.6f} … {last / _NS_PER_S:.6f} s; the images span "
            f"{images[0][0] / _NS_PER_S:.6f} … {images[-1][0] / _NS_PER_S:.6f} s). Image names are "
            "seconds with a decimal point or integer nanoseconds; trajectory timestamps are seconds"
        )
    if before or after:
        logger.info("%s: left out %d image(s) before the first pose and %d after the last of %s",
                    images_folder, before, after, trajectory_path)

    return parsed_sequence(
        trajectory_path, f"{scene}/{folder.name}", scene=scene, camera=CAMERA, intrinsics=intrinsics,
        images=[image for _, image, _ in frames], positions=[pose[2] for _, _, pose in frames],
        quaternions=[pose[3] for _, _, pose in frames], timestamps=[stamp / _NS_PER_S for stamp, _, _ in frames])
