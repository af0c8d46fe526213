"""Any vipr dataset as ROS 2 bags with a rosbag.yaml; ``vipr synth … --format rosbag`` (:func:`synth_bags`).

Each recording becomes one MCAP file ``OUT/<scene>/<recording>.mcap`` holding, for each camera,
``/<camera>/image_raw`` (sensor_msgs/Image, rgb8), ``/<camera>/camera_info`` (once, where the
dataset has intrinsics) and ``/<camera>/pose`` (geometry_msgs/PoseStamped of the camera's optical
frame in ``map``), all stamped with the frame's time. A recording is a sequence, or the sequences
of one run where a rig records several cameras at once (the synthetic ``sequences.json`` names
the run). ``OUT/rosbag.yaml`` names the topics and the train and test bags, so that
``dataset.format: rosbag`` (:mod:`vipr.data.rosbag`) reads the same frames and poses back.
"""

from __future__ import annotations

import shutil
from collections import defaultdict
from pathlib import Path

import cv2
import yaml

from vipr.core.errors import DataError
from vipr.core.files import atomic_write_text
from vipr.core.mcap_writer import McapWriter
from vipr.core.ros_messages import CAMERA_INFO, IMAGE, POSE, camera_info_message, image_message, pose_stamped
from vipr.data.records import Sequence
from vipr.data.rosbag import DESCRIPTION
from vipr.data.sevenscenes import read_seven_scenes

#: Stamps of a dataset without timestamps start here (seconds), so that none is zero ("unset" in ROS).
FIRST_STAMP_S = 1_700_000_000
DEFAULT_RATE_HZ = 10.0


def frame_stamps(sequence: Sequence) -> list[int]:
    """Integer-nanosecond stamps of a sequence's frames: its timestamps, else its frame rate, else 10 Hz."""
    if sequence.timestamps is not None:
        return [int(round(float(t) * 1e9)) for t in sequence.timestamps]
    rate = float(sequence.metadata.get("frame_rate_hz") or DEFAULT_RATE_HZ)
    return [FIRST_STAMP_S * 1_000_000_000 + int(round(index * 1e9 / rate)) for index in range(len(sequence))]


def recordings(sequences: list[Sequence]) -> dict[str, list[Sequence]]:
    """``<scene>/<recording>`` → the camera streams recorded together (a run's cameras, else one sequence)."""
    by_run = defaultdict(list)
    for sequence in sequences:
        by_run[(sequence.scene, sequence.metadata.get("run") or sequence.name)].append(sequence)
    grouped = {}
    for (scene, run), streams in by_run.items():
        name = run if len(streams) > 1 else streams[0].name.split("/")[-1]
        grouped[f"{scene}/{name}"] = sorted(streams, key=lambda sequence: sequence.camera)
    return grouped


def write_bag(path: Path, streams: list[Sequence]) -> None:
    """One MCAP bag of ``streams`` (one per camera), messages in stamp order."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapWriter(path) as writer:
        messages = []
        for stream in streams:
            stamps = frame_stamps(stream)
            messages += [(stamp, stream.camera, index, stream) for index, stamp in enumerate(stamps)]
            if stream.intrinsics is not None:
                writer.write(f"/{stream.camera}/camera_info", CAMERA_INFO, stamps[0],
                             camera_info_message(writer.store, stamps[0], f"{stream.camera}_optical", stream.intrinsics))
        for stamp, camera, index, stream in sorted(messages, key=lambda message: message[:3]):
            bgr = cv2.imread(str(stream.images[index]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise DataError(f"{stream.images[index]}: cannot be read as an image")
            frame = f"{camera}_optical"
            writer.write(f"/{camera}/image_raw", IMAGE, stamp,
                         image_message(writer.store, stamp, frame, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
            writer.write(f"/{camera}/pose", POSE, stamp,
                         pose_stamped(writer.store, stamp, "map", stream.positions[index], stream.quaternions[index]))


def write_bag_dataset(train: list[Sequence], test: list[Sequence], out: str | Path) -> Path:
    """Write the bags of ``train`` and ``test`` and ``OUT/rosbag.yaml``; returns ``out``.

    Raises:
        DataError: a recording lacks a camera that others have (rosbag.yaml's cameras are every bag's).
    """
    out = Path(out)
    splits = {"train": recordings(train), "test": recordings(test)}
    cameras = sorted({sequence.camera for sequence in train + test})
    for split, grouped in splits.items():
        for name, streams in grouped.items():
            missing = sorted(set(cameras) - {stream.camera for stream in streams})
            if missing:
                raise DataError(f"{name} ({split}) has no stream of camera {', '.join(missing)}; every bag of a "
                                "rosbag dataset records the same cameras")
    try:
        written = set()
        for grouped in splits.values():
            for name, streams in grouped.items():
                if name not in written:  # a sequence may be in both splits
                    write_bag(out / f"{name}.mcap", streams)
                    written.add(name)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    description = {
        "cameras": [{"image_topic": f"/{camera}/image_raw", "camera_info": f"/{camera}/camera_info",
                     "pose_topic": f"/{camera}/pose", "name": camera} for camera in cameras],
        "tolerance_s": 0.001,
        "splits": {split: [f"{name}.mcap" for name in grouped] for split, grouped in splits.items()},
    }
    if any(sequence.intrinsics is None for sequence in train + test):
        for camera in description["cameras"]:
            del camera["camera_info"]
    atomic_write_text(out / DESCRIPTION, "# Written by vipr (vipr.data.rosbag_export): the topics and splits of these bags.\n"
                      + yaml.safe_dump(description, sort_keys=False))
    return out


def synth_bags(*, preset: str, out: str | Path, seed: int = 0, overwrite: bool = False, progress: bool = True,
               **sizes) -> Path:
    """``vipr synth --format rosbag``: render ``preset`` in the 7-Scenes layout beside ``out``, then write
    its frames and poses as bags (with ``synth.json``) into ``out``, which appears only when whole."""
    import tempfile

    from vipr.synth import synth
    from vipr.synth.writer import atomic_folder

    out = Path(out)
    with atomic_folder(out, overwrite) as root:
        frames = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".frames", dir=root.parent))
        try:
            synth(preset=preset, out=str(frames / "frames"), seed=seed, overwrite=True, progress=progress, **sizes)
            write_bag_dataset(read_seven_scenes(frames / "frames", "train", None),
                              read_seven_scenes(frames / "frames", "test", None), root)
            shutil.copy(frames / "frames" / "synth.json", root / "synth.json")
        finally:
            shutil.rmtree(frames, ignore_errors=True)
    return out.absolute()
