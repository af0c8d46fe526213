"""Reader for ROS bags: a robot's recording as a dataset (``dataset.format: rosbag``).

Layout under ``ROOT``::

    ROOT/rosbag.yaml                   which topics hold the images and the poses, and the splits
    ROOT/<bags>                        ROS 1 ``.bag`` files, ROS 2 bag folders (sqlite3 or MCAP),
                                       or single ROS 2 ``.mcap`` files, anywhere below ROOT

``rosbag.yaml``::

    cameras:                           # one camera stream per entry
      - image_topic: /cam0/image_raw   # sensor_msgs/Image or sensor_msgs/CompressedImage
        camera_info: /cam0/camera_info # optional: sensor_msgs/CameraInfo, the intrinsics
        pose_topic: /cam0/pose         # PoseStamped, PoseWithCovarianceStamped or nav_msgs/Odometry
        # or  tf: [map, cam0_optical]  # the tf chain from the map frame to the camera frame
        name: cam0                     # optional (default: the topic's first part)
    tolerance_s: 0.02                  # optional: how far an image's stamp may be from its pose's
    splits:
      train: [quickstart/seq-01.mcap, quickstart/seq-02.mcap]
      test:
        - quickstart/seq-03.mcap
        - {bag: drive.bag, from_s: 30, to_s: 90}   # a time range, seconds after the bag's start

``pose_topic`` or ``tf`` may also stand at the top level, for every camera that names neither.
The pose must be the camera's, in the optical frame of REP 103 (x right, y down, z forward, the
camera axes of docs/design.md §2), in the map frame: a tf chain ends at an ``*_optical_frame``,
not at a body frame. A tf chain takes, at each image stamp, every link's transform nearest in
time (static links from ``/tf_static``); a dynamic link further than the tolerance leaves the
image without a pose.

Pairing: each image (header stamp) takes the pose whose header stamp is nearest, if it is at most
``tolerance_s`` away (default 20 ms, as the TUM reader). Images without a pose are left out and
listed in a warning (at most ten, then a count); a bag whose poses never come within the tolerance
of its images is an error giving both time spans.

Streams: one :class:`~vipr.data.records.Sequence` per bag (or time range) and camera, named
``<folder>/<bag stem>`` (``<folder>/<bag stem>/<camera>`` where a bag has several cameras, whose
streams then share the run ``<folder>/<bag stem>``, a row of the report; a time range adds
``@<from>-<to>s`` to the bag stem), ``<folder>`` being the bag's folder under ROOT (ROOT's own name for a bag at
the top). ``Sequence.timestamps`` are the images' stamps in seconds.

Reading streams the bag one message at a time, so a bag larger than memory is read; the images
are decoded once and written as PNG files under ``ROOT/.vipr-cache/bags/`` with an index of the
pairs, published whole (a folder renamed into place). Later reads, and every epoch, use those
files and read no bag; the entry's key covers the bag's size and modification time and the
camera's entry in rosbag.yaml, so a changed bag or setting is read again.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from vipr.core.camera import Intrinsics
from vipr.core.errors import ConfigError, DataError
from vipr.core.files import canonical_json, is_disk_full, no_space, temp_folder_beside, text_sha256
from vipr.core.ros_messages import CAMERA_INFO, IMAGE_TYPES, POSE_TYPES, TF, message_pose, stamp_ns, transform_pose
from vipr.data.layout import Split, check_root, check_split
from vipr.data.records import Sequence
from vipr.data.tum import DEFAULT_TOLERANCE_S, nearest

__all__ = ["DESCRIPTION", "BagCamera", "image_bgr", "open_bag", "read_description",
           "read_rosbag", "topic_connections"]

log = logging.getLogger(__name__)

DESCRIPTION = "rosbag.yaml"
CACHE = Path(".vipr-cache") / "bags"
LISTED = 10  # unpaired images named in the warning


@dataclass(frozen=True)
class BagCamera:
    """One camera of rosbag.yaml: its image topic, optional camera_info, and its pose source
    (``pose_topic``, or ``tf`` = (parent frame, child frame))."""

    image_topic: str
    name: str
    camera_info: str | None = None
    pose_topic: str | None = None
    tf: tuple[str, str] | None = None

    def key(self) -> dict:
        return {"image_topic": self.image_topic, "camera_info": self.camera_info, "pose_topic": self.pose_topic,
                "tf": list(self.tf) if self.tf else None}


@dataclass(frozen=True)
class BagPart:
    """A bag of a split, whole or a time range (seconds after the bag's first message)."""

    path: Path
    start_s: float | None = None
    stop_s: float | None = None


def _fail(root: Path, message: str) -> DataError:
    return DataError(f"{root / DESCRIPTION}: {message}")


def _camera(root: Path, entry, defaults: dict, index: int) -> BagCamera:
    where = f"cameras[{index}]"
    if not isinstance(entry, dict) or not isinstance(entry.get("image_topic"), str):
        raise _fail(root, f"{where} needs image_topic: <topic> (a sensor_msgs/Image or CompressedImage topic)")
    unknown = set(entry) - {"image_topic", "camera_info", "pose_topic", "tf", "name"}
    if unknown:
        raise _fail(root, f"{where}: unknown key {sorted(unknown)[0]!r}; expected image_topic, camera_info, "
                          "pose_topic, tf, name")
    pose_topic = entry.get("pose_topic", None if "tf" in entry else defaults.get("pose_topic"))
    tf = entry.get("tf", None if "pose_topic" in entry else defaults.get("tf"))
    if (pose_topic is None) == (tf is None):
        raise _fail(root, f"{where} ({entry['image_topic']}): give one pose source, pose_topic: <topic> or "
                          "tf: [<map frame>, <camera frame>]")
    if tf is not None and (not isinstance(tf, list) or len(tf) != 2 or not all(isinstance(f, str) for f in tf)):
        raise _fail(root, f"{where}: tf must be [<parent frame>, <camera frame>], got {tf!r}")
    name = entry.get("name") or entry["image_topic"].strip("/").split("/")[0] or f"cam{index}"
    return BagCamera(entry["image_topic"], str(name), entry.get("camera_info"), pose_topic,
                     tuple(tf) if tf is not None else None)


def _part(root: Path, entry, split: str) -> BagPart:
    if isinstance(entry, str):
        entry = {"bag": entry}
    if not isinstance(entry, dict) or not isinstance(entry.get("bag"), str):
        raise _fail(root, f"splits.{split}: each entry is a bag path or {{bag: <path>, from_s: <s>, to_s: <s>}}, "
                          f"got {entry!r}")
    path = root / entry["bag"]
    if not path.exists():
        raise _fail(root, f"splits.{split}: {entry['bag']} does not exist under {root}")
    start, stop = entry.get("from_s"), entry.get("to_s")
    for key, value in (("from_s", start), ("to_s", stop)):
        if value is not None and (not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0):
            raise _fail(root, f"splits.{split}: {entry['bag']} {key} must be a number of seconds >= 0, got {value!r}")
    if start is not None and stop is not None and stop <= start:
        raise _fail(root, f"splits.{split}: {entry['bag']} to_s {stop} must be after from_s {start}")
    return BagPart(path, start, stop)


def read_description(root: Path, split: Split) -> tuple[list[BagCamera], float, list[BagPart]]:
    """The cameras, the tolerance (s) and the bags of ``split`` that ``ROOT/rosbag.yaml`` names."""
    path = root / DESCRIPTION
    if not path.is_file():
        raise DataError(f"dataset.root {root}: no {DESCRIPTION} (it names the bags' image and pose topics and the "
                        "splits; see docs/datasets.md, ROS bags)")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise _fail(root, f"not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(values, dict):
        raise _fail(root, "expected a mapping with cameras and splits")
    unknown = set(values) - {"cameras", "pose_topic", "tf", "tolerance_s", "splits"}
    if unknown:
        raise _fail(root, f"unknown key {sorted(unknown)[0]!r}; expected cameras, pose_topic, tf, tolerance_s, splits")
    entries = values.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise _fail(root, "cameras must list at least one camera ({image_topic: …, pose_topic: …})")
    cameras = [_camera(root, entry, values, index) for index, entry in enumerate(entries)]
    tolerance = values.get("tolerance_s", DEFAULT_TOLERANCE_S)
    if not isinstance(tolerance, (int, float)) or not math.isfinite(tolerance) or tolerance < 0:
        raise _fail(root, f"tolerance_s must be a number of seconds >= 0, got {tolerance!r}")
    splits = values.get("splits")
    if not isinstance(splits, dict) or not isinstance(splits.get(split), list) or not splits[split]:
        raise _fail(root, f"splits.{split} must list at least one bag")
    return cameras, float(tolerance), [_part(root, entry, split) for entry in splits[split]]


def read_rosbag(root: Path, split: Split, scenes: list[str] | None) -> list[Sequence]:
    """The ``split`` camera streams of the bags under ``root`` (see the module docstring); ``scenes``
    keeps the bags of those folders under root."""
    check_split(split)
    root = check_root(root)
    cameras, tolerance, parts = read_description(root, split)
    sequences = []
    for part in parts:
        folder = _folder(root, part.path)
        if scenes is not None and folder not in scenes:
            continue
        for camera in cameras:
            sequences.append(_sequence(root, folder, part, camera, tolerance, several=len(cameras) > 1))
    if not sequences:
        raise DataError(f"dataset.root {root}: no bag of the {split} split is in dataset.scenes {scenes}")
    return sequences


def _folder(root: Path, bag: Path) -> str:
    relative = bag.relative_to(root).parent
    return root.name if relative == Path(".") else relative.as_posix()


def _sequence(root: Path, folder: str, part: BagPart, camera: BagCamera, tolerance: float, several: bool) -> Sequence:
    run = f"{folder}/{part.path.name.removesuffix('.mcap').removesuffix('.bag').removesuffix('.db3')}"
    if part.start_s is not None or part.stop_s is not None:
        run += f"@{part.start_s or 0:g}-{part.stop_s if part.stop_s is not None else 'end'}s"
    name = f"{run}/{camera.name}" if several else run
    stat = part.path.stat() if part.path.is_file() else max((p.stat() for p in part.path.iterdir()),
                                                             key=lambda s: s.st_mtime_ns)
    key = text_sha256(canonical_json({"bag": part.path.relative_to(root).as_posix(), "size": stat.st_size,
                                      "mtime_ns": stat.st_mtime_ns, "camera": camera.key(), "tolerance": tolerance,
                                      "from_s": part.start_s, "to_s": part.stop_s}))[:16]
    entry = root / CACHE / f"{part.path.stem}-{camera.name}-{key}"
    if not (entry / "index.json").is_file():
        _extract(part, camera, tolerance, entry)
    index = json.loads((entry / "index.json").read_text())
    if index["unpaired"]:
        listed = ", ".join(f"{stamp / 1e9:.3f} s" for stamp in index["unpaired"][:LISTED])
        more = len(index["unpaired"]) - LISTED
        log.warning("%s: %d images on %s have no pose within %g s and are left out (stamps %s%s)", part.path,
                    len(index["unpaired"]), camera.image_topic, tolerance, listed,
                    f" and {more} more" if more > 0 else "")
    intrinsics = Intrinsics(**index["intrinsics"]) if index["intrinsics"] else None
    return Sequence(
        name=name, scene=folder, camera=camera.name,
        images=tuple(entry / f"{stamp}.png" for stamp in index["stamps"]),
        positions=torch.tensor(index["positions"], dtype=torch.float64).reshape(-1, 3),
        quaternions=torch.tensor(index["quaternions"], dtype=torch.float64).reshape(-1, 4),
        timestamps=torch.tensor(index["stamps"], dtype=torch.float64) / 1e9,
        intrinsics=intrinsics, metadata={"bag": str(part.path), "image_topic": camera.image_topic,
                                         # a rig's cameras recorded together: the report's row per run
                                         **({"run": run} if several else {})})


def open_bag(path: Path):
    """An open rosbags ``AnyReader`` of one bag (a ROS 1 .bag, a ROS 2 folder, .mcap or .db3 file).

    Raises:
        DataError: not a bag rosbags can open (the file named, with rosbags' reason).
    """
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise ConfigError("dataset.format rosbag needs the rosbags library: pip install 'vipr[ros]'") from None
    from vipr.core.mcap_writer import typestore

    reader = AnyReader([path], default_typestore=typestore())
    try:
        reader.open()
    except Exception as error:  # rosbags raises its own error types, and struct/OSError on damaged files
        if path.suffix == ".mcap" and path.is_file():
            raise DataError(mcap_damage(path, error)) from None
        raise DataError(f"{path}: not a readable ROS bag ({error})") from None
    return reader


def mcap_damage(path: Path, error: Exception) -> str:
    """What is whole in an MCAP file rosbags cannot open: records are opcode u8, length u64, content
    (https://mcap.dev/spec); scanning them finds where the last whole one ends."""
    import struct

    size = path.stat().st_size
    with path.open("rb") as handle:
        if handle.read(8) != b"\x89MCAP0\r\n":
            return f"{path}: not an MCAP file (no MCAP magic at its start; {error})"
        end, messages, footer = 8, 0, False
        while True:
            head = handle.read(9)
            if len(head) < 9:
                break
            opcode, length = struct.unpack("<BQ", head)
            if end + 9 + length > size:
                break
            handle.seek(length, 1)
            end += 9 + length
            messages += opcode == 0x05
            footer = footer or opcode == 0x02
    if footer:
        return f"{path}: a damaged MCAP file ({error})"
    return (f"{path}: truncated MCAP file: its records are whole up to byte {end} of {size} bytes "
            f"({messages} unchunked messages before that), and rosbags reads only a complete file "
            f"(copy it again, or rebuild it with the mcap CLI's `mcap recover`)")


def topic_connections(reader, path: Path, topic: str, types: tuple[str, ...], what: str):
    """The reader's connections of ``topic``; a DataError listing the bag's topics where it has none,
    or naming the type where it is none of ``types``."""
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:
        listed = ", ".join(f"{c.topic} ({c.msgtype})" for c in sorted(reader.connections, key=lambda c: c.topic))
        raise DataError(f"{path}: no topic {topic} ({what}); the bag's topics are: {listed or 'none'}")
    if connections[0].msgtype not in types:
        raise DataError(f"{path}: topic {topic} is {connections[0].msgtype}; the {what} must be one of {', '.join(types)}")
    return connections


def _extract(part: BagPart, camera: BagCamera, tolerance: float, entry: Path) -> None:
    """Stream the bag once: write each image as PNG, collect the poses; pair them; publish the folder."""
    entry.parent.mkdir(parents=True, exist_ok=True)
    for stale in entry.parent.glob(f".tmp-{entry.name}*"):
        shutil.rmtree(stale, ignore_errors=True)
    temp = temp_folder_beside(entry.parent, prefix=f".tmp-{entry.name}")
    try:
        images, poses, intrinsics = _read_part(part, camera, temp)
        stamps, positions, quaternions, unpaired = _pair(part, camera, images, poses, tolerance)
        for stamp in unpaired:
            (temp / f"{stamp}.png").unlink()
        (temp / "index.json").write_text(json.dumps({
            "stamps": stamps, "positions": positions, "quaternions": quaternions, "unpaired": unpaired,
            "intrinsics": intrinsics}))
        os.replace(temp, entry)
    except BaseException as error:
        shutil.rmtree(temp, ignore_errors=True)
        if is_disk_full(error):
            raise no_space(entry) from None
        raise


def _read_part(part: BagPart, camera: BagCamera, out: Path) -> tuple[list[int], dict, dict | None]:
    import cv2

    reader = open_bag(part.path)
    try:
        wanted = topic_connections(reader, part.path, camera.image_topic, IMAGE_TYPES, "image topic")
        if camera.pose_topic:
            wanted += topic_connections(reader, part.path, camera.pose_topic, POSE_TYPES, "pose topic")
        else:
            wanted += [c for c in reader.connections if c.topic in ("/tf", "/tf_static") and c.msgtype == TF]
            if not any(c.topic == "/tf" or c.topic == "/tf_static" for c in wanted):
                topic_connections(reader, part.path, "/tf", (TF,), "tf chain")
        if camera.camera_info:
            wanted += topic_connections(reader, part.path, camera.camera_info, (CAMERA_INFO,), "camera_info")
        first = reader.start_time
        start = None if part.start_s is None else first + int(part.start_s * 1e9)
        stop = None if part.stop_s is None else first + int(part.stop_s * 1e9)
        images, poses, intrinsics, read, last = [], {"samples": [], "links": {}}, None, 0, first
        try:
            for connection, time, data in reader.messages(connections=wanted, start=start, stop=stop):
                message = reader.deserialize(data, connection.msgtype)
                read, last = read + 1, time
                if connection.topic == camera.image_topic:
                    stamp = stamp_ns(message.header)
                    png = cv2.imencode(".png", image_bgr(message, part.path, camera.image_topic))[1]
                    (out / f"{stamp}.png").write_bytes(png.tobytes())
                    images.append(stamp)
                elif connection.topic == camera.camera_info:
                    if intrinsics is None:
                        k = [float(value) for value in message.k]
                        intrinsics = {"fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5], "width": int(message.width),
                                      "height": int(message.height)}
                elif connection.msgtype == TF:
                    for stamped in message.transforms:
                        link = poses["links"].setdefault(stamped.child_frame_id, {"parent": stamped.header.frame_id,
                                                                                   "samples": []})
                        link["samples"].append((0 if connection.topic == "/tf_static" else stamp_ns(stamped.header),
                                                *transform_pose(stamped)))
                else:
                    poses["samples"].append((stamp_ns(message.header), *message_pose(message)))
        except (DataError, OSError):
            raise
        except Exception as error:  # a damaged chunk or record part-way through the bag
            raise DataError(f"{part.path}: truncated or damaged bag: read {read} messages, up to "
                            f"{(last - first) / 1e9:.3f} s after its start ({error})") from None
    finally:
        reader.close()
    return images, poses, intrinsics


def image_bgr(message, path: Path, topic: str) -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR of an Image or CompressedImage message (rosbags-image converts it); a
    DataError naming the encoding where it is not 8-bit colour or grey."""
    from rosbags.image import message_to_cvimage

    encoding = getattr(message, "encoding", None) or getattr(message, "format", "?")
    try:
        image = message_to_cvimage(message, "bgr8")
    except Exception:
        image = None
    if image is None or image.dtype != np.uint8 or image.ndim != 3:
        raise DataError(f"{path}: {topic} has image encoding {encoding!r}, which vipr cannot read as colour; "
                        "expected rgb8, bgr8, rgba8, bgra8, mono8, a Bayer or YUV 8-bit encoding, or a "
                        "JPEG/PNG CompressedImage")
    return image


def _pair(part: BagPart, camera: BagCamera, images: list[int], poses: dict, tolerance: float):
    """Each image's pose within the tolerance: (stamps, positions, quaternions, unpaired stamps)."""
    if not images:
        raise DataError(f"{part.path}: no message on {camera.image_topic}" + (" in the time range" if part.start_s or part.stop_s else ""))
    limit = int(round(tolerance * 1e9))
    lookup = _pose_lookup(part, camera, poses, limit)
    stamps, positions, quaternions, unpaired = [], [], [], []
    for stamp in sorted(images):
        pose = lookup(stamp)
        if pose is None:
            unpaired.append(stamp)
            continue
        position, quaternion = pose
        quaternion = quaternion / np.linalg.norm(quaternion)
        if quaternion[0] < 0:
            quaternion = -quaternion
        stamps.append(stamp)
        positions.extend(float(value) for value in position)
        quaternions.extend(float(value) for value in quaternion)
    if not stamps:
        span = _pose_span(camera, poses)
        raise DataError(f"{part.path}: the poses on {camera.pose_topic or 'tf ' + ' → '.join(camera.tf)} ({span}) never "
                        f"come within {tolerance:g} s of the images on {camera.image_topic} "
                        f"({min(images) / 1e9:.3f}–{max(images) / 1e9:.3f} s)")
    return stamps, positions, quaternions, unpaired


def _nearest(times: list[int], stamp: int, limit: int) -> int | None:
    """Index of the time nearest to ``stamp`` if it is at most ``limit`` ns away, else None."""
    if not times:
        return None
    closest = nearest(times, stamp)
    return closest if abs(times[closest] - stamp) <= limit else None


def _pose_lookup(part: BagPart, camera: BagCamera, poses: dict, limit: int):
    """stamp → (position, quaternion) or None: the nearest pose sample, or the tf chain's composed links."""
    if camera.pose_topic:
        samples = sorted(poses["samples"], key=lambda sample: sample[0])
        times = [sample[0] for sample in samples]
        return lambda stamp: (None if (i := _nearest(times, stamp, limit)) is None else samples[i][1:])
    parent, child = camera.tf
    chain, frame = [], child
    links = poses["links"]
    while frame != parent:
        if frame not in links:
            known = ", ".join(f"{link['parent']} → {name}" for name, link in sorted(links.items()))
            raise DataError(f"{part.path}: the tf tree has no chain from {parent} to {child} (no parent of "
                            f"{frame}; its links: {known or 'none'})")
        link = links[frame]
        samples = sorted(link["samples"], key=lambda sample: sample[0])
        chain.append((samples, [sample[0] for sample in samples], all(sample[0] == 0 for sample in samples)))
        frame = link["parent"]
        if len(chain) > len(links):
            raise DataError(f"{part.path}: the tf tree has a loop through {frame}")

    def lookup(stamp: int):
        from vipr.core.geometry import quaternion_multiply, quaternion_rotate

        position = torch.zeros(3, dtype=torch.float64)
        quaternion = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        for samples, times, static in chain:  # from the camera up: T_parent_camera = T_link · T_so_far
            i = len(samples) - 1 if static else _nearest(times, stamp, limit)
            if i is None:
                return None
            link_position, link_quaternion = (torch.as_tensor(value, dtype=torch.float64) for value in samples[i][1:])
            position = link_position + quaternion_rotate(link_quaternion, position)
            quaternion = quaternion_multiply(link_quaternion, quaternion)
        return position.numpy(), quaternion.numpy()

    return lookup


def _pose_span(camera: BagCamera, poses: dict) -> str:
    times = [sample[0] for sample in poses["samples"]] if camera.pose_topic else [
        sample[0] for link in poses["links"].values() for sample in link["samples"] if sample[0]]
    return "no pose messages" if not times else f"{min(times) / 1e9:.3f}–{max(times) / 1e9:.3f} s"
