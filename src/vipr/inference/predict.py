"""Streaming ViPR on an image folder or a video, poses written as TUM and/or CSV (``vipr predict``).

    vipr predict --pe_checkpoint runs/quickstart/pe/checkpoints/last.ckpt --images DIR --out poses.tum
    vipr predict --pe_checkpoint … --video drive.avi --out poses.tum --out poses.csv

(``vipr predict --config …`` predicts a dataset split with LightningCLI instead.)

Outputs, chosen by suffix (several ``--out`` allowed):

* ``.tum`` / ``.txt``: TUM trajectory lines ``timestamp x y z qx qy qz qw`` (TUM's x, y, z, w
  quaternion order, converted at this border, docs/design.md §2);
* ``.csv``: ``sequence,frame,x,y,z,qw,qx,qy,qz`` (docs/design.md §5's predictions format).

Frame t's pose is written once frame t+2 has been read (2 frames of latency); frame 0 and the
last two frames get none, as no full window t-1 … t+2 contains them as frame t. A PE with a
context of K > 3 frames adds K // 2 frames of latency and K // 2 uncovered frames at each end.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from pathlib import Path

from vipr.core.errors import ConfigError
from vipr.inference.frames import Frame, folder_frames, folder_images, video_frames
from vipr.inference.streaming import StreamingPose, StreamingViPR
from vipr.core.files import atomic_write_text

FORMATS = {".tum": "tum", ".txt": "tum", ".csv": "csv"}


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
        history.pop(frame.index - vipr.latency - 1, None)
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
    """``sequence,frame,x,y,z,qw,qx,qy,qz`` rows (docs/design.md §5)."""
    lines = ["sequence,frame,x,y,z,qw,qx,qy,qz"]
    for frame, pose in results:
        values = [*pose.position.tolist(), *pose.quaternion.tolist()]
        lines.append(f"{sequence},{frame.index}," + ",".join(f"{value:.7g}" for value in values))
    return "\n".join(lines) + "\n"


def predict(*, images: str | None, video: str | None, pe_checkpoint: str, apr_checkpoint: str | None = None,
            rpr_checkpoint: str | None = None, flow_weights: str | None = None, outputs: list[str],
            pattern: str | None = None, fps: float | None = None, sequence: str | None = None, device: str = "cpu") -> None:
    """Streaming ViPR over the frames of ``images`` (a folder) or ``video``, poses written to ``outputs``."""
    formats = [(path, output_format(path)) for path in outputs]
    source = Path(images or video).expanduser()
    # The inputs are checked before the checkpoints are loaded (seconds), so a typo fails at once.
    if images:
        folder_images(source, pattern)
    elif not source.is_file():
        raise ConfigError(f"--video {source}: no such file")
    frames = folder_frames(source, fps, pattern) if images else video_frames(source)
    vipr = StreamingViPR.from_checkpoints(pe_checkpoint, apr_checkpoint, rpr_checkpoint, device=device,
                                          flow_weights=flow_weights)
    results = stream_poses(vipr, frames)
    name = sequence or (source.name if images else source.stem)
    for path, kind in formats:
        atomic_write_text(path, tum_text(results) if kind == "tum" else csv_text(results, name))
    print(f"vipr predict: {vipr.frames_seen} frames of {source}, {len(results)} poses "
          f"(frames {results[0][0].index if results else '–'} to {results[-1][0].index if results else '–'}; "
          f"latency {vipr.latency} frames) → {', '.join(outputs)}", file=sys.stderr)
