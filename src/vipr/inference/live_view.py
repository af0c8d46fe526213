"""A live view of ``vipr predict`` in Foxglove (``--foxglove``), over the Foxglove SDK's WebSocket server.

The server listens on 127.0.0.1 only (a robot's poses are not for the network at large; forward
the port over SSH to watch from elsewhere). Open Foxglove, "Open connection", Foxglove WebSocket,
``ws://localhost:8765``. Channels, each message stamped with its image's time:

* ``/vipr/image``: foxglove.RawImage, the newest frame (``bgr8``), as it is read;
* ``/vipr/pose``: foxglove.PoseInFrame, the camera's pose in ``map`` once the PE gives it;
* ``/vipr/path``: foxglove.PosesInFrame, every pose so far, at most once a second of the stamps
  (as in the bag: the path grows with the run);
* ``/tf``: foxglove.FrameTransforms, ``map`` → ``vipr_camera``.

``wait_s`` holds the first frame back until a viewer subscribes to ``/vipr/pose`` (at most that
many seconds), so that a short recording is not over before Foxglove has connected. At the end,
with a viewer subscribed, the server stays up :data:`LINGER_S` more: stopping it drops what it has
not sent yet (the SDK has no flush), and a viewer that reads slowly would miss the last poses.
"""

from __future__ import annotations

import sys
import threading
import time

from vipr.core.errors import ConfigError
from vipr.inference.bag_output import CAMERA_FRAME, MAP_FRAME, PATH_PERIOD_NS, PATH_TOPIC, POSE_TOPIC, TF_TOPIC

IMAGE_TOPIC = "/vipr/image"
#: Seconds the server stays up after the last pose while a viewer is subscribed (see the module docstring).
LINGER_S = 2.0


def _time(stamp: int):
    from foxglove.messages import Timestamp

    return Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000)


class FoxgloveView:
    """Serve the frames and poses of a ``vipr predict`` run to Foxglove on ``127.0.0.1:port`` (0: any free port)."""

    def __init__(self, port: int = 8765, wait_s: float = 0.0):
        try:
            import foxglove
            from foxglove.channels import (FrameTransformsChannel, PoseInFrameChannel, PosesInFrameChannel,
                                           RawImageChannel)
        except ImportError:
            raise ConfigError("--foxglove needs the Foxglove SDK: pip install 'vipr[live]'") from None
        subscribed = self.subscribed = threading.Event()

        class Listener:
            def on_subscribe(self, client, channel) -> None:
                if channel.topic == POSE_TOPIC:
                    subscribed.set()

        try:
            self.server = foxglove.start_server(name="vipr", host="127.0.0.1", port=port, server_listener=Listener())
        except Exception as error:  # the SDK raises RuntimeError for a port in use
            raise ConfigError(f"--foxglove_port {port}: cannot serve on 127.0.0.1:{port} ({error})") from None
        self.port = self.server.port
        self.image = RawImageChannel(IMAGE_TOPIC)
        self.pose_channel = PoseInFrameChannel(POSE_TOPIC)
        self.path = PosesInFrameChannel(PATH_TOPIC)
        self.tf = FrameTransformsChannel(TF_TOPIC)
        self.poses = []
        self.last_path = None
        print(f"vipr predict: Foxglove live view on ws://127.0.0.1:{self.port}", file=sys.stderr, flush=True)
        if wait_s > 0 and not self.subscribed.wait(wait_s):
            print(f"vipr predict: no viewer subscribed to {POSE_TOPIC} within {wait_s:g} s; going on",
                  file=sys.stderr, flush=True)

    def frame(self, frame) -> None:
        """Log a newly read frame's image."""
        from foxglove.messages import RawImage

        height, width, _ = frame.bgr.shape
        self.image.log(RawImage(timestamp=_time(frame.stamp()), frame_id=CAMERA_FRAME, width=width, height=height,
                                encoding="bgr8", step=width * 3, data=frame.bgr.tobytes()), log_time=frame.stamp())

    def pose(self, frame, pose) -> None:
        """Log frame t's pose, the path so far and the transform."""
        from foxglove.messages import FrameTransform, FrameTransforms, Pose, PoseInFrame, PosesInFrame, Quaternion, Vector3

        stamp = frame.stamp()
        x, y, z = (float(value) for value in pose.position)
        w, qx, qy, qz = (float(value) for value in pose.quaternion)
        placed = Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=w))
        self.poses.append(placed)
        self.pose_channel.log(PoseInFrame(timestamp=_time(stamp), frame_id=MAP_FRAME, pose=placed), log_time=stamp)
        if self.last_path is None or stamp - self.last_path >= PATH_PERIOD_NS:
            self.path.log(PosesInFrame(timestamp=_time(stamp), frame_id=MAP_FRAME, poses=list(self.poses)),
                          log_time=stamp)
            self.last_path = stamp
        self.tf.log(FrameTransforms(transforms=[FrameTransform(
            timestamp=_time(stamp), parent_frame_id=MAP_FRAME, child_frame_id=CAMERA_FRAME,
            translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=qx, y=qy, z=qz, w=w))]), log_time=stamp)

    def close(self) -> None:
        if self.subscribed.is_set():
            time.sleep(LINGER_S)
        self.server.stop()
