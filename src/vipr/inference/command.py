"""``vipr predict`` on an image folder or a video: streaming ViPR, poses written as TUM and/or CSV.

    vipr predict --pe-checkpoint runs/quickstart/pe/checkpoints/last.ckpt --images DIR --out poses.tum
    vipr predict --pe-checkpoint … --video drive.avi --out poses.tum --out poses.csv

``vipr predict --config …`` (LightningCLI, on a dataset split) is unchanged: ``vipr.orchestration.cli.main``
hands ``predict`` here only when it is given ``--images`` or ``--video``.

Outputs, chosen by suffix (several ``--out`` allowed):

* ``.tum`` / ``.txt``: TUM trajectory lines ``timestamp x y z qx qy qz qw`` (TUM's x, y, z, w
  quaternion order, converted at this border, DESIGN.md §2);
* ``.csv``: ``sequence,frame,x,y,z,qw,qx,qy,qz`` (DESIGN.md §5's predictions format).

Frame t's pose is written once frame t+2 has been read (2 frames of latency); frame 0 and the
last two frames get none, as no full window t-1 … t+2 contains them as frame t.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable
from pathlib import Path

from vipr.core.errors import ConfigError
from vipr.inference.frames import Frame, folder_frames, folder_images, video_frames
from vipr.inference.streaming import StreamingPose, StreamingViPR
from vipr.core.files import atomic_write_text

#: Arguments that make ``vipr predict`` this command rather than LightningCLI's.
STREAMING_FLAGS = ("--images", "--video", "--pe-checkpoint")
FORMATS = {".tum": "tum", ".txt": "tum", ".csv": "csv"}


def is_streaming(args: list[str]) -> bool:
    """Whether ``vipr predict`` ``args`` ask for streaming prediction (``--images``/``--video``/``--pe-checkpoint``)."""
    return any(arg.split("=", 1)[0] in STREAMING_FLAGS for arg in args)


def parser() -> argparse.ArgumentParser:
    result = argparse.ArgumentParser(
        prog="vipr predict",
        description="Streaming ViPR on an image folder or a video: one pose per frame, 2 frames behind the newest. "
                    "(`vipr predict --config …` predicts a dataset split with LightningCLI instead.)")
    source = result.add_mutually_exclusive_group(required=True)
    source.add_argument("--images", metavar="DIR", help="folder of frames in name order (7-Scenes *.color.png, "
                        "else every .png/.jpg/… file)")
    source.add_argument("--video", metavar="FILE", help="a video file OpenCV can read")
    result.add_argument("--pe-checkpoint", required=True, metavar="CKPT", help="the PE stage's checkpoint")
    result.add_argument("--apr-checkpoint", metavar="CKPT", help="instead of the PE's hparams.apr_checkpoint")
    result.add_argument("--rpr-checkpoint", metavar="CKPT", help="instead of the PE's hparams.rpr_checkpoint")
    result.add_argument("--flow-weights", metavar="FILE", help="instead of the RPR run's flow weights path")
    result.add_argument("--out", action="append", required=True, metavar="FILE",
                        help="poses.tum (TUM: timestamp x y z qx qy qz qw) or poses.csv "
                             "(sequence,frame,x,y,z,qw,qx,qy,qz); repeat for both")
    result.add_argument("--pattern", metavar="GLOB", help="with --images: which files, e.g. '*.jpg'")
    result.add_argument("--fps", type=float, default=30.0, help="with --images: frame rate for TUM timestamps")
    result.add_argument("--sequence", help="the CSV's sequence column (default: the folder's or video's name)")
    result.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, …")
    return result


def output_format(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"--out {path}: unknown suffix {suffix or '(none)'}; expected one of {', '.join(FORMATS)}")
    return FORMATS[suffix]


def stream_poses(vipr: StreamingViPR, frames: Iterable[Frame]) -> list[tuple[Frame, StreamingPose]]:
    """Push every frame; each pose with the frame it belongs to (frame t, not the newest)."""
    vipr.reset()
    history: dict[int, Frame] = {}
    results = []
    for frame in frames:
        history[frame.index] = Frame(frame.index, frame.timestamp, frame.name, bgr=None)
        pose = vipr.push(frame.bgr)
        if pose is not None:
            results.append((history.pop(pose.frame), pose))
        history.pop(frame.index - 3, None)
    return results


def tum_text(results: list[tuple[Frame, StreamingPose]]) -> str:
    """TUM lines ``timestamp x y z qx qy qz qw`` (quaternion reordered from w, x, y, z)."""
    lines = ["# timestamp x y z qx qy qz qw (vipr streaming, camera-to-world)"]
    for frame, pose in results:
        x, y, z = pose.position.tolist()
        qw, qx, qy, qz = pose.quaternion.tolist()
        lines.append(f"{frame.timestamp:.6f} {x:.6f} {y:.6f} {z:.6f} {qx:.7f} {qy:.7f} {qz:.7f} {qw:.7f}")
    return "\n".join(lines) + "\n"


def csv_text(results: list[tuple[Frame, StreamingPose]], sequence: str) -> str:
    """``sequence,frame,x,y,z,qw,qx,qy,qz`` rows (DESIGN.md §5)."""
    lines = ["sequence,frame,x,y,z,qw,qx,qy,qz"]
    for frame, pose in results:
        values = [*pose.position.tolist(), *pose.quaternion.tolist()]
        lines.append(f"{sequence},{frame.index}," + ",".join(f"{value:.7g}" for value in values))
    return "\n".join(lines) + "\n"


def predict(args: list[str]) -> None:
    """The ``vipr predict --images|--video`` command (raw arguments, see :mod:`vipr.orchestration.cli`)."""
    options = parser().parse_args(args)
    formats = [(path, output_format(path)) for path in options.out]
    source = Path(options.images or options.video).expanduser()
    # The inputs are checked before the checkpoints are loaded (seconds), so a typo fails at once.
    if options.images:
        folder_images(source, options.pattern)
    elif not source.is_file():
        raise ConfigError(f"--video {source}: no such file")
    frames = (folder_frames(source, options.fps, options.pattern) if options.images else video_frames(source))
    vipr = StreamingViPR.from_checkpoints(options.pe_checkpoint, options.apr_checkpoint, options.rpr_checkpoint,
                                          device=options.device, flow_weights=options.flow_weights)
    results = stream_poses(vipr, frames)
    sequence = options.sequence or (source.name if options.images else source.stem)
    for path, kind in formats:
        atomic_write_text(path, tum_text(results) if kind == "tum" else csv_text(results, sequence))
    print(f"vipr predict: {vipr.frames_seen} frames of {source}, {len(results)} poses "
          f"(frames 1 to {vipr.frames_seen - 3}; latency 2 frames) → {', '.join(options.out)}", file=sys.stderr)
