"""Frames of one camera stream for online inference: an image folder, a video file or a ROS bag's image topic.

Training decodes each image with :func:`vipr.core.images.load_rgb` (``cv2.imdecode`` to BGR,
``cv2.resize`` with the area filter to the configured shorter side, BGR → RGB). Online, a frame
is decoded once and then resized twice (for the APR and for the flow, which may use other sizes),
so it uses :func:`~vipr.core.images.decode_bgr` and :func:`~vipr.core.images.resized_rgb`, the
two steps ``load_rgb`` is made of; tests/inference/test_inference.py pins that they give ``load_rgb``'s bytes.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

# The same decoding and resizing as training (vipr.core.images.load_rgb is these two steps).
from vipr.core.images import decode_bgr
from vipr.core.errors import ConfigError, DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class Frame:
    """One decoded frame: ``bgr (H, W, 3)`` uint8 as OpenCV decodes it, its index in the stream,
    a timestamp in seconds and a name (the file name, ``frame-N`` for a video, the stamp for a bag);
    ``stamp_ns``: a bag image's header stamp, exact (a float of seconds is not, at epoch times)."""

    index: int
    timestamp: float
    name: str
    bgr: np.ndarray
    stamp_ns: int | None = None

    def stamp(self) -> int:
        """The frame's time in integer nanoseconds: the bag's stamp, else the timestamp's."""
        return self.stamp_ns if self.stamp_ns is not None else int(round(self.timestamp * 1e9))


def folder_images(folder: str | Path, pattern: str | None = None) -> list[Path]:
    """The frames of an image folder in name order.

    With ``pattern`` (a glob such as ``"*.png"``) exactly those files; otherwise the 7-Scenes
    colour frames (``*.color.png``) when there are any (the folder also holds depth images),
    else every file with an image suffix.

    Raises:
        ConfigError: no such folder, or no image in it.
    """
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise ConfigError(f"--images {folder}: no such folder")
    if pattern is not None:
        paths = sorted(folder.glob(pattern))
    else:
        paths = sorted(folder.glob("*.color.*")) or sorted(
            path for path in folder.iterdir() if path.suffix.lower() in IMAGE_SUFFIXES)
    paths = [path for path in paths if path.is_file()]
    if not paths:
        raise ConfigError(f"--images {folder}: no image files"
                          + (f" matching {pattern!r}" if pattern else f" ({', '.join(IMAGE_SUFFIXES)})"))
    return paths


def folder_frames(folder: str | Path, fps: float | None = None, pattern: str | None = None,
                  on_bad_frame: Literal["stop", "skip"] = "stop") -> Iterator[Frame]:
    """Frames of an image folder; timestamps ``index / fps`` (image files carry no time), or with
    no ``fps`` the frame index in seconds, as the report's TUM files of a dataset without
    timestamps (vipr.runs.report), so that evo pairs the two frame by frame.

    An unreadable file is a DataError naming it (``stop``), or with ``skip`` a warning on stderr and
    the next file (the stream then has a gap; its index is not reused).
    """
    for index, path in enumerate(folder_images(folder, pattern)):
        try:
            bgr = decode_bgr(path)
        except DataError as error:
            if on_bad_frame == "stop":
                raise DataError(f"{error} (frame {index}; --on_bad_frame skip goes on without it)") from None
            print(f"vipr predict: skipped frame {index}: {error}", file=sys.stderr, flush=True)
            continue
        yield Frame(index, float(index) if fps is None else index / fps, path.name, bgr)


def video_frames(path: str | Path) -> Iterator[Frame]:
    """Frames of a video read with ``cv2.VideoCapture``; timestamps ``index / fps`` with the
    container's frame rate (``CAP_PROP_POS_MSEC`` differs between OpenCV's decoders).

    Raises:
        ConfigError: the file is missing or OpenCV cannot open it.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"--video {path}: no such file")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ConfigError(f"--video {path}: OpenCV cannot open it (no decoder for this format?)")
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    try:
        index = 0
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            yield Frame(index, index / fps, f"frame-{index:06d}", bgr)
            index += 1
    finally:
        capture.release()


def bag_frames(path: str | Path, topic: str) -> Iterator[Frame]:
    """Frames of an image topic of a ROS bag (sensor_msgs/Image or CompressedImage), streamed one
    message at a time; timestamps are the header stamps in seconds, names the stamps in nanoseconds
    (what :class:`~vipr.inference.bag_output.BagPoseWriter` stamps each pose with).

    Raises:
        ConfigError: no such bag.
        DataError: not a readable bag, no such topic (the bag's topics listed), an encoding vipr cannot read.
    """
    from vipr.core.ros_messages import IMAGE_TYPES, stamp_ns
    from vipr.data.rosbag import image_bgr, open_bag, topic_connections

    path = Path(path).expanduser()
    if not path.exists():
        raise ConfigError(f"--bag {path}: no such bag file or folder")
    reader = open_bag(path)
    try:
        connections = topic_connections(reader, path, topic, IMAGE_TYPES, "--image_topic")
        for index, (connection, _, data) in enumerate(reader.messages(connections=connections)):
            message = reader.deserialize(data, connection.msgtype)
            stamp = stamp_ns(message.header)
            yield Frame(index, stamp / 1e9, str(stamp), image_bgr(message, path, topic), stamp)
    finally:
        reader.close()
