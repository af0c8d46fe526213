"""Poses into a ROS 2 bag (``vipr predict … --out poses.mcap``).

Each pose is written as it comes (:class:`~vipr.core.mcap_writer.McapWriter`: the file is a valid
bag after every message, so a killed run leaves the poses so far), stamped with its image's stamp:

* ``/vipr/pose``: geometry_msgs/PoseWithCovarianceStamped in ``map``, the covariance where the
  method gives one (the online PE; :func:`vipr.core.ros_messages.map_covariance`), else zeros;
* ``/tf``: tf2_msgs/TFMessage, ``map`` → ``vipr_camera`` (the camera's optical frame);
* ``/vipr/path``: nav_msgs/Path of every pose so far, at most once per second of the stamps (and
  with the first pose), so that a long run does not write a path per frame (its size grows with
  the run).
"""

from __future__ import annotations

from pathlib import Path

from vipr.core.mcap_writer import McapWriter
from vipr.core.ros_messages import PATH, POSE_WITH_COVARIANCE, TF, path_message, pose_stamped, pose_with_covariance, transform

MAP_FRAME = "map"
CAMERA_FRAME = "vipr_camera"
POSE_TOPIC, PATH_TOPIC, TF_TOPIC = "/vipr/pose", "/vipr/path", "/tf"
PATH_PERIOD_NS = 1_000_000_000


class BagPoseWriter:
    """Append each (frame, pose) of ``vipr predict`` to the bag at ``path``."""

    def __init__(self, path: str | Path):
        self.writer = McapWriter(path, overwrite=True)
        self.path = self.writer.path
        self.poses = []
        self.last_path = None

    def __call__(self, stamp: int, pose) -> None:
        store = self.writer.store
        self.writer.write(POSE_TOPIC, POSE_WITH_COVARIANCE, stamp,
                          pose_with_covariance(store, stamp, MAP_FRAME, pose.position, pose.quaternion, pose.covariance))
        self.writer.write(TF_TOPIC, TF, stamp,
                          transform(store, stamp, MAP_FRAME, CAMERA_FRAME, pose.position, pose.quaternion))
        self.poses.append(pose_stamped(store, stamp, MAP_FRAME, pose.position, pose.quaternion))
        if self.last_path is None or stamp - self.last_path >= PATH_PERIOD_NS:
            self.writer.write(PATH_TOPIC, PATH, stamp, path_message(store, stamp, MAP_FRAME, self.poses))
            self.last_path = stamp

    def close(self) -> None:
        self.writer.close()
