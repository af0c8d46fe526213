"""ROS messages to and from vipr's poses and frames (docs/design.md §2, and §3 "ROS bags").

Conventions at this border:

* A ROS pose is a position and a quaternion (x, y, z, w), **w last**; vipr's quaternion is
  (w, x, y, z) with w >= 0. Both are camera-to-world (the pose of the camera in the map frame).
* The camera is the optical frame of REP 103 (x right, y down, z forward), vipr's camera axes:
  a bag's pose source must name that frame (``*_optical_frame`` in a tf tree), not a body frame.
* Stamps are integer nanoseconds (``builtin_interfaces/Time`` sec + nanosec), so that pairing
  images with poses loses nothing to float rounding.
* ``PoseWithCovarianceStamped.covariance`` is 6 × 6 row-major over (x, y, z, rotation about x, y,
  z), both in the header's frame (the map). vipr's online PE gives the position's covariance in
  world axes and the rotation's as a rotation vector in the camera frame, without cross terms; the
  rotation block is turned into map axes with the pose's rotation (R Σ Rᵀ). A method that gives
  no covariance writes zeros.
"""

from __future__ import annotations

import numpy as np
import torch

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
TF = "tf2_msgs/msg/TFMessage"
POSE_TYPES = (POSE, POSE_WITH_COVARIANCE, ODOMETRY)
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)


def stamp_ns(header) -> int:
    """A message header's stamp in integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def header(store, stamp: int, frame_id: str):
    types = store.types
    sec, nanosec = divmod(int(stamp), 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                        frame_id=frame_id)


def pose_message(store, position, quaternion):
    """``geometry_msgs/Pose`` of a camera centre ``(3,)`` and a (w, x, y, z) quaternion ``(4,)``."""
    types = store.types
    x, y, z = (float(value) for value in position)
    w, qx, qy, qz = (float(value) for value in quaternion)
    return types["geometry_msgs/msg/Pose"](position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                                           orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=w))


def pose_stamped(store, stamp: int, frame_id: str, position, quaternion):
    return store.types[POSE](header=header(store, stamp, frame_id), pose=pose_message(store, position, quaternion))


def map_covariance(quaternion, covariance: torch.Tensor | None) -> np.ndarray:
    """The 36 row-major values of ROS's pose covariance from vipr's ``(2, 3, 3)`` blocks (the
    position's in world axes, the rotation vector's in the camera frame; no cross terms), or zeros
    where there is none."""
    full = np.zeros((6, 6))
    if covariance is None:
        return full.reshape(36)
    from vipr.core.geometry import quaternion_to_matrix

    rotation = quaternion_to_matrix(torch.as_tensor(quaternion, dtype=torch.float64))
    blocks = covariance.double()
    full[:3, :3] = blocks[0].numpy()
    full[3:, 3:] = (rotation @ blocks[1] @ rotation.T).numpy()
    return full.reshape(36)


def pose_with_covariance(store, stamp: int, frame_id: str, position, quaternion, covariance: torch.Tensor | None):
    types = store.types
    return types[POSE_WITH_COVARIANCE](
        header=header(store, stamp, frame_id),
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose_message(store, position, quaternion),
                                                           covariance=map_covariance(quaternion, covariance)))


def transform(store, stamp: int, parent: str, child: str, position, quaternion):
    """``tf2_msgs/TFMessage`` with one transform ``parent`` → ``child`` (the child's pose in the parent)."""
    types = store.types
    x, y, z = (float(value) for value in position)
    w, qx, qy, qz = (float(value) for value in quaternion)
    stamped = types["geometry_msgs/msg/TransformStamped"](
        header=header(store, stamp, parent), child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=w)))
    return types[TF](transforms=[stamped])


def path_message(store, stamp: int, frame_id: str, poses: list):
    """``nav_msgs/Path`` of ``PoseStamped`` messages (every pose so far)."""
    return store.types[PATH](header=header(store, stamp, frame_id), poses=list(poses))


def image_message(store, stamp: int, frame_id: str, rgb: np.ndarray):
    """``sensor_msgs/Image`` ``rgb8`` of an ``(H, W, 3)`` uint8 RGB array."""
    height, width, _ = rgb.shape
    return store.types[IMAGE](header=header(store, stamp, frame_id), height=height, width=width, encoding="rgb8",
                              is_bigendian=0, step=width * 3, data=np.ascontiguousarray(rgb).reshape(-1))


def camera_info_message(store, stamp: int, frame_id: str, intrinsics):
    """``sensor_msgs/CameraInfo`` of a pinhole camera without distortion (:class:`~vipr.core.camera.Intrinsics`)."""
    types = store.types
    fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    return types[CAMERA_INFO](
        header=header(store, stamp, frame_id), height=intrinsics.height, width=intrinsics.width,
        distortion_model="plumb_bob", d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64),
        r=np.eye(3).reshape(9), p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64),
        binning_x=0, binning_y=0,
        roi=types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def message_pose(message) -> tuple[np.ndarray, np.ndarray]:
    """Position ``(3,)`` and (w, x, y, z) quaternion ``(4,)`` of a PoseStamped, PoseWithCovarianceStamped
    or Odometry message (the pose of its child frame in its header frame)."""
    pose = message.pose
    while hasattr(pose, "pose"):  # PoseWithCovariance, Odometry's pose
        pose = pose.pose
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z])


def transform_pose(stamped) -> tuple[np.ndarray, np.ndarray]:
    """Translation ``(3,)`` and (w, x, y, z) quaternion ``(4,)`` of a TransformStamped."""
    t, q = stamped.transform.translation, stamped.transform.rotation
    return np.array([t.x, t.y, t.z]), np.array([q.w, q.x, q.y, q.z])
