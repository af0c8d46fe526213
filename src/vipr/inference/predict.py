"""Streaming ViPR on an image folder, a video or a ROS bag, poses written as TUM, CSV and/or a ROS 2 bag (``vipr predict``).

    vipr predict --pe_checkpoint runs/quickstart/pe/checkpoints/last.ckpt --images DIR --out poses.tum
    vipr predict --pe_checkpoint … --video drive.avi --out poses.tum --out poses.csv
    vipr predict --pe_checkpoint … --bag run.mcap --image_topic /cam0/image_raw --out poses.mcap

(``vipr predict --config …`` predicts a dataset split with LightningCLI instead.)

Outputs, chosen by suffix (several ``--out`` allowed):

* ``.tum`` / ``.txt``: TUM trajectory lines ``timestamp x y z qx qy qz qw`` (TUM's x, y, z, w
  quaternion order, converted at this border, docs/design.md §2);
* ``.csv``: ``sequence,frame,x,y,z,qw,qx,qy,qz`` (docs/design.md §5's predictions format);
* ``.mcap``: a ROS 2 bag with /vipr/pose (PoseWithCovarianceStamped), /vipr/path and /tf, each
  stamped with its image's stamp (:mod:`vipr.inference.bag_output`).

With the online PE, which gives each pose a covariance, ``<first --out's stem>_covariance.csv``
beside the first output holds it: ``sequence,frame`` and the upper triangles of the position's
(world axes, m²) and the rotation's (rotation vector in the camera frame, rad²) covariances
(:data:`vipr.core.consistency.COVARIANCE_COLUMNS`), or ``--covariance FILE.csv``. The online PE
writes frame t's pose once frame t+1 (look-ahead 1) or frame t (look-ahead 0) has been read.

Frame t's pose is written once frame t+2 has been read (2 frames of latency); frame 0 and the
last two frames get none, as no full window t-1 … t+2 contains them as frame t. A PE with a
context of K > 3 frames adds K // 2 frames of latency and K // 2 uncovered frames at each end.
"""

from __future__ import annotations

import itertools
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import torch

from vipr.core.errors import ConfigError, DataError
from vipr.core.files import is_disk_full, no_space
from vipr.inference.frames import Frame, bag_frames, folder_frames, folder_images, video_frames
from vipr.inference.online import open_stream
from vipr.inference.streaming import StreamingPose, StreamingViPR, streaming_threads

FORMATS = {".tum": "tum", ".txt": "tum", ".csv": "csv", ".mcap": "mcap"}


def output_format(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"--out {path}: unknown suffix {suffix or '(none)'}; expected one of {', '.join(FORMATS)}")
    return FORMATS[suffix]


def stream_poses(vipr: StreamingViPR, frames: Iterable[Frame],
                 on_pose: Callable[[Frame, StreamingPose], None] | None = None,
                 progress: bool = False, on_frame: Callable[[Frame], None] | None = None,
                 ) -> list[tuple[Frame, StreamingPose]]:
    """Push every frame; each pose with the frame it belongs to (frame t, not the newest).

    ``on_pose`` is called with each pose as it comes (the writers flush it at once), ``on_frame``
    with each frame as it is read (the live view); ``progress`` shows frames and frames per second
    on stderr.
    """
    from tqdm import tqdm

    vipr.reset()
    # By push order: the stream's own count, also where a skipped file left a gap in the indices.
    history: dict[int, Frame] = {}
    results = []
    for pushed, frame in enumerate(tqdm(frames, desc="vipr predict", unit="frame", disable=not progress,
                                        file=sys.stderr)):
        history[pushed] = Frame(frame.index, frame.timestamp, frame.name, bgr=None, stamp_ns=frame.stamp_ns)
        if on_frame is not None:
            on_frame(frame)
        pose = vipr.push(frame.bgr)
        if pose is not None:
            result = (history.pop(pose.frame), pose)
            results.append(result)
            if on_pose is not None:
                on_pose(*result)
        history.pop(pushed - vipr.latency - 1, None)
    return results


def tum_line(frame: Frame, pose: StreamingPose) -> str:
    x, y, z = pose.position.tolist()
    qw, qx, qy, qz = pose.quaternion.tolist()
    return f"{frame.timestamp:.6f} {x:.6f} {y:.6f} {z:.6f} {qx:.7f} {qy:.7f} {qz:.7f} {qw:.7f}"


def csv_line(frame: Frame, pose: StreamingPose, sequence: str) -> str:
    values = [*pose.position.tolist(), *pose.quaternion.tolist()]
    return f"{sequence},{frame.index}," + ",".join(f"{value:.7g}" for value in values)


TUM_HEADER = "# timestamp x y z qx qy qz qw (vipr streaming, camera-to-world)"
CSV_HEADER = "sequence,frame,x,y,z,qw,qx,qy,qz"


def tum_text(results: list[tuple[Frame, StreamingPose]]) -> str:
    """TUM lines ``timestamp x y z qx qy qz qw`` (quaternion reordered from w, x, y, z)."""
    return "\n".join([TUM_HEADER, *(tum_line(frame, pose) for frame, pose in results)]) + "\n"


def csv_text(results: list[tuple[Frame, StreamingPose]], sequence: str) -> str:
    """``sequence,frame,x,y,z,qw,qx,qy,qz`` rows (docs/design.md §5)."""
    return "\n".join([CSV_HEADER, *(csv_line(frame, pose, sequence) for frame, pose in results)]) + "\n"


def covariance_line(frame: Frame, pose: StreamingPose, sequence: str) -> str:
    from vipr.core.consistency import upper_triangle

    values = upper_triangle(pose.covariance.double()).flatten().tolist()
    return f"{sequence},{frame.index}," + ",".join(f"{value:.6e}" for value in values)


def covariance_header() -> str:
    from vipr.core.consistency import COVARIANCE_COLUMNS

    return ",".join(("sequence", "frame", *COVARIANCE_COLUMNS))


class PoseWriters:
    """The ``--out`` files (and the covariance CSV), each pose appended and flushed as it comes: a
    run stopped at any point leaves every pose so far in complete lines, valid TUM or CSV."""

    def __init__(self, outputs: list[tuple[str, str]], sequence: str):
        self.sequence = sequence
        self.files = []
        for path, kind in outputs:
            path = Path(path).expanduser()
            if kind == "mcap":
                from vipr.inference.bag_output import BagPoseWriter

                self.files.append((BagPoseWriter(path), kind, path))
                continue
            handle = open(path, "w")
            self.files.append((handle, kind, path))
            self._write(len(self.files) - 1, {"tum": TUM_HEADER, "csv": CSV_HEADER,
                                              "covariance": covariance_header()}[kind])

    def __call__(self, frame: Frame, pose: StreamingPose) -> None:
        for index, (handle, kind, _) in enumerate(self.files):
            if kind == "mcap":
                handle(frame.stamp(), pose)
                continue
            if kind == "tum":
                line = tum_line(frame, pose)
            elif kind == "csv":
                line = csv_line(frame, pose, self.sequence)
            else:
                line = covariance_line(frame, pose, self.sequence)
            self._write(index, line)

    def _write(self, index: int, line: str) -> None:
        handle, _, path = self.files[index]
        complete = handle.tell()
        try:
            handle.write(line + "\n")
            handle.flush()
        except OSError as error:
            if not is_disk_full(error):
                raise
            # A full disk may have taken part of the line: cut the file back to its complete lines.
            self.files[index] = (_discard(handle), self.files[index][1], path)
            os.truncate(path, complete)
            raise no_space(path) from None

    def close(self) -> None:
        for handle, _, _ in self.files:
            if handle is not None:
                handle.close()


def _discard(handle):
    """Close ``handle`` without flushing what its buffer still holds (the disk has no room for it)."""
    try:
        os.close(handle.fileno())
        handle.close()
    except OSError:
        pass
    return None


def predict(*, images: str | None, video: str | None, pe_checkpoint: str, apr_checkpoint: str | None = None,
            bag: str | None = None, image_topic: str | None = None,
            rpr_checkpoint: str | None = None, flow_weights: str | None = None, outputs: list[str],
            pattern: str | None = None, fps: float | None = None, sequence: str | None = None, device: str = "cpu",
            on_bad_frame: str = "stop", progress: bool = True, threads: int | None = None,
            overlap: bool = True, covariance: str | None = None, foxglove_port: int | None = None,
            foxglove_wait_s: float = 0.0) -> None:
    """Streaming ViPR over the frames of ``images`` (a folder), ``video`` or ``image_topic`` of ``bag``, poses written to
    ``outputs`` as they come, with ``threads`` torch intra-op threads (default:
    :func:`~vipr.inference.streaming.streaming_threads`); with ``foxglove_port`` the frames and poses
    are also served live (:mod:`vipr.inference.live_view`)."""
    formats = [(path, output_format(path)) for path in outputs]
    source = Path(images or video or bag).expanduser()
    # The inputs are checked before the checkpoints are loaded (seconds), so a typo fails at once.
    if images:
        folder_images(source, pattern)
        frames = folder_frames(source, fps, pattern, on_bad_frame)
    elif bag:
        if not image_topic:
            raise ConfigError("vipr predict --bag: give --image_topic TOPIC (a sensor_msgs/Image or CompressedImage topic)")
        frames = bag_frames(source, image_topic)
        first = next(frames, None)  # opens the bag and checks the topic and its encoding now
        if first is None:
            raise DataError(f"--bag {source}: no message on {image_topic}")
        frames = itertools.chain([first], frames)
    elif not source.is_file():
        raise ConfigError(f"--video {source}: no such file")
    else:
        frames = video_frames(source)
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads {threads}: expected 1 or more")
    torch.set_num_threads(threads or streaming_threads(device, overlap))
    vipr = open_stream(pe_checkpoint, apr_checkpoint, rpr_checkpoint, device=device, flow_weights=flow_weights,
                       overlap=overlap)
    gives_covariance = hasattr(vipr, "online")
    if covariance is not None and not gives_covariance:
        raise ConfigError(f"--covariance {covariance}: the PE at {pe_checkpoint} gives no covariance (the online PE does)")
    if gives_covariance:
        covariance = covariance or str(Path(outputs[0]).with_name(Path(outputs[0]).stem + "_covariance.csv"))
        formats.append((covariance, "covariance"))
        outputs = [*outputs, covariance]
    writers = PoseWriters(formats, sequence or (source.name if images else source.stem))
    view = None

    def on_pose(frame: Frame, pose: StreamingPose) -> None:
        writers(frame, pose)
        if view is not None:
            view.pose(frame, pose)

    try:
        if foxglove_port is not None:
            from vipr.inference.live_view import FoxgloveView

            view = FoxgloveView(foxglove_port, foxglove_wait_s)
        results = stream_poses(vipr, frames, on_pose=on_pose, progress=progress,
                               on_frame=None if view is None else view.frame)
    finally:
        writers.close()
        if view is not None:
            view.close()
    print(f"vipr predict: {vipr.frames_seen} frames of {source}, {len(results)} poses "
          f"(frames {results[0][0].index if results else '–'} to {results[-1][0].index if results else '–'}; "
          f"latency {vipr.latency} frames) → {', '.join(outputs)}", file=sys.stderr)
