"""ROS bags: datasets read from bags (vipr.data.rosbag), the synthetic data written as bags
(vipr.data.rosbag_export, vipr synth --format rosbag), poses written into a bag (vipr predict --bag
… --out poses.mcap), and the one-line errors of a bad bag.

The bags are real ROS 2 MCAP files, written by vipr's MCAP writer and read by the rosbags library.
"""

from __future__ import annotations

import shutil
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from helpers import data_error, free_port

from vipr.core import ros_messages
from vipr.core.mcap_writer import McapWriter, typestore
from vipr.data import read_sequences
from vipr.data.rosbag_export import write_bag_dataset
from vipr.data.sevenscenes import read_seven_scenes

T0 = 1_700_000_000 * 1_000_000_000


@pytest.fixture(scope="module")
def bag_root(synthetic_root, tmp_path_factory) -> Path:
    """The tiny synthetic quickstart as bags (one MCAP per sequence) with its rosbag.yaml."""
    out = tmp_path_factory.mktemp("bags") / "quickstart_bag"
    return write_bag_dataset(read_seven_scenes(synthetic_root, "train", None),
                             read_seven_scenes(synthetic_root, "test", None), out)


@pytest.fixture(scope="module")
def bag_pipeline(bag_root, tmp_path_factory):
    """The tiny quickstart pipeline (APR, RPR, the paper's PE, the online PE, the EKF) on the bag dataset."""
    from pipelines import write_pipeline
    from vipr.orchestration.cli import main

    folder = tmp_path_factory.mktemp("bag_pipeline")
    config = write_pipeline(folder, bag_root, folder / "runs", stages=("apr", "rpr", "pe", "pe_online"),
                            fusion=("fusion_ekf",))
    values = yaml.safe_load(config.read_text())
    values["dataset"]["format"] = "rosbag"
    config.write_text(yaml.safe_dump(values))
    assert main(["pipeline", "--config", str(config)]) == 0
    return folder / "runs"


def read_back(path: Path) -> dict[str, list]:
    """topic → [(log time, message)] of a bag, read with rosbags."""
    from rosbags.highlevel import AnyReader

    found = {}
    with AnyReader([path], default_typestore=typestore()) as reader:
        for connection, time, data in reader.messages():
            found.setdefault(connection.topic, []).append((time, reader.deserialize(data, connection.msgtype)))
    return found


@pytest.mark.parametrize("split", ["train", "test"])
def test_a_bag_dataset_gives_back_the_frames_and_poses_it_was_written_from(synthetic_root, bag_root, split):
    source = read_seven_scenes(synthetic_root, split, None)
    bags = read_sequences(bag_root, "rosbag", split)
    assert [sequence.name for sequence in bags] == [sequence.name for sequence in source]
    for bag, original in zip(bags, source):
        assert len(bag) == len(original) and bag.camera == original.camera
        torch.testing.assert_close(bag.positions, original.positions, rtol=0, atol=1e-12)
        torch.testing.assert_close(bag.quaternions, original.quaternions, rtol=0, atol=1e-12)
        assert bag.intrinsics == original.intrinsics
        for extracted, image in zip(bag.images[::9], original.images[::9]):
            assert np.array_equal(cv2.imread(str(extracted)), cv2.imread(str(image)))
        # The stamps are the frame rate's (3.5 Hz in the quickstart), from an epoch-sized start.
        spacing = torch.diff(bag.timestamps)
        assert torch.allclose(spacing, torch.full_like(spacing, 1 / 3.5), atol=1e-9)
        assert bag.timestamps[0] >= 1.7e9


def test_reading_again_uses_the_extracted_frames_and_reads_no_bag(bag_root, monkeypatch):
    first = read_sequences(bag_root, "rosbag", "test")
    import vipr.data.rosbag as rosbag

    def no_bag(path):
        raise AssertionError(f"read the bag {path} again")

    monkeypatch.setattr(rosbag, "open_bag", no_bag)
    again = read_sequences(bag_root, "rosbag", "test")
    assert [sequence.images for sequence in again] == [sequence.images for sequence in first]
    assert all(path.is_file() for path in again[0].images)
    # The extracted frames' folder, published from a temp folder, has the mode mkdir() gives.
    from vipr.core.files import created_mode

    assert stat.S_IMODE(first[0].images[0].parent.stat().st_mode) == created_mode(folder=True)


def test_synth_writes_bags_that_read_as_a_dataset(tmp_path):
    from vipr.orchestration.cli import main

    out = tmp_path / "bags"
    assert main(["synth", "--preset", "quickstart", "--format", "rosbag", "--out", str(out), "--width", "32",
                 "--height", "24", "--frames", "6"]) == 0
    description = yaml.safe_load((out / "rosbag.yaml").read_text())
    assert description["splits"] == {"train": ["warehouse/seq-01.mcap", "warehouse/seq-02.mcap"],
                                     "test": ["warehouse/seq-03.mcap"]}
    assert sorted(path.name for path in out.iterdir()) == ["rosbag.yaml", "synth.json", "warehouse"]
    assert not list(tmp_path.glob(".*"))  # the 7-Scenes frames it was made from are gone
    topics = read_back(out / "warehouse" / "seq-03.mcap")
    assert sorted(topics) == ["/cam0/camera_info", "/cam0/image_raw", "/cam0/pose"]
    assert len(topics["/cam0/image_raw"]) == 6 and topics["/cam0/image_raw"][0][1].encoding == "rgb8"
    (test,) = read_sequences(out, "rosbag", "test")
    assert len(test) == 6 and test.intrinsics.width == 32


def pose_of(store, kind: str, stamp: int, position):
    """A pose message of ``kind`` (PoseStamped, PoseWithCovarianceStamped or Odometry) at ``position``."""
    stamped = ros_messages.pose_stamped(store, stamp, "map", position, [1, 0, 0, 0])
    if kind == ros_messages.POSE:
        return stamped
    with_covariance = store.types["geometry_msgs/msg/PoseWithCovariance"](pose=stamped.pose, covariance=np.zeros(36))
    if kind == ros_messages.POSE_WITH_COVARIANCE:
        return store.types[kind](header=stamped.header, pose=with_covariance)
    zero = store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = store.types["geometry_msgs/msg/TwistWithCovariance"](
        twist=store.types["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36))
    return store.types[kind](header=stamped.header, child_frame_id="cam_optical", pose=with_covariance, twist=twist)


def bag(path: Path, *, images=8, poses_offset_s=0.0, encoding="rgb8", tf=False, rate_hz=10.0,
        pose_type=ros_messages.POSE) -> Path:
    """A one-camera bag: images on /cam/image, poses on /gt/pose (or a tf chain map → base → cam_optical);
    ``encoding`` "png" writes CompressedImage messages."""
    store = typestore()
    with McapWriter(path) as writer:
        for index in range(images):
            stamp = T0 + int(index * 1e9 / rate_hz)
            pose_stamp = stamp + int(poses_offset_s * 1e9)
            pixels = np.full((6, 8, 3), 10 * index, np.uint8)
            image_type = ros_messages.IMAGE
            if encoding == "rgb8":
                message = ros_messages.image_message(store, stamp, "cam_optical", pixels)
            elif encoding == "png":
                image_type = ros_messages.COMPRESSED_IMAGE
                message = store.types[image_type](header=ros_messages.header(store, stamp, "cam_optical"), format="png",
                                                  data=np.frombuffer(cv2.imencode(".png", pixels)[1], np.uint8))
            else:
                message = store.types[ros_messages.IMAGE](
                    header=ros_messages.header(store, stamp, "cam_optical"), height=6, width=8, encoding=encoding,
                    is_bigendian=0, step=32, data=np.zeros(6 * 32, np.uint8))
            # Logged when the image is (an unindexed bag is read in log-time order), stamped as the pose.
            if tf:
                writer.write("/tf", ros_messages.TF, stamp,
                             ros_messages.transform(store, pose_stamp, "map", "base", [index, 0, 0], [1, 0, 0, 0]))
            else:
                writer.write("/gt/pose", pose_type, stamp, pose_of(store, pose_type, pose_stamp, [index, 0, 0]))
            writer.write("/cam/image", image_type, stamp, message)
        if tf:  # the camera's optical frame 0.5 m above the base, turned 90° about x
            half = np.sqrt(0.5)
            writer.write("/tf_static", ros_messages.TF, T0 + int(images * 1e9 / rate_hz),
                         ros_messages.transform(store, T0, "base", "cam_optical", [0, 0, 0.5], [half, half, 0, 0]))
    return path


def describe(root: Path, bag_name: str = "run.mcap", test=None, **camera) -> Path:
    entry = {"image_topic": "/cam/image", "pose_topic": "/gt/pose", **camera}
    entry = {key: value for key, value in entry.items() if value is not None}
    (root / "rosbag.yaml").write_text(yaml.safe_dump({"cameras": [entry],
                                                      "splits": {"train": [bag_name], "test": test or [bag_name]}}))
    return root


@pytest.mark.parametrize("pose_type", [ros_messages.POSE, ros_messages.POSE_WITH_COVARIANCE, ros_messages.ODOMETRY])
@pytest.mark.parametrize("encoding", ["rgb8", "png"])
def test_every_pose_source_and_image_message_reads(tmp_path, pose_type, encoding):
    bag(tmp_path / "run.mcap", pose_type=pose_type, encoding=encoding)
    (sequence,) = read_sequences(describe(tmp_path), "rosbag", "train")
    assert sequence.positions[:, 0].tolist() == list(range(8))
    assert cv2.imread(str(sequence.images[3]))[0, 0].tolist() == [30, 30, 30]


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite3"])
def test_ros1_bags_and_ros2_sqlite3_folders_read_as_the_mcap_does(tmp_path, kind):
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    source = bag(tmp_path / "source.mcap")
    target = tmp_path / ("run.bag" if kind == "ros1" else "run")
    convert([source], target, "sqlite3", 8, None, "file", typestore(),
            get_typestore(Stores.ROS1_NOETIC) if kind == "ros1" else None, [], [], [], [])
    (converted,) = read_sequences(describe(tmp_path, target.name), "rosbag", "train")
    (original,) = read_sequences(describe(tmp_path, "source.mcap"), "rosbag", "train")
    torch.testing.assert_close(converted.positions, original.positions)
    torch.testing.assert_close(converted.timestamps, original.timestamps)
    assert np.array_equal(cv2.imread(str(converted.images[5])), cv2.imread(str(original.images[5])))


def test_a_split_by_time_range_keeps_those_frames(tmp_path):
    bag(tmp_path / "run.mcap")
    describe(tmp_path, test=[{"bag": "run.mcap", "from_s": 0.25, "to_s": 0.55}])
    (sequence,) = read_sequences(tmp_path, "rosbag", "test")
    assert sequence.positions[:, 0].tolist() == [3.0, 4.0, 5.0]
    assert sequence.name == f"{tmp_path.name}/run@0.25-0.55s"
    assert len(read_sequences(tmp_path, "rosbag", "train")[0]) == 8


def test_a_tf_chain_composes_its_links_at_each_image_stamp(tmp_path):
    bag(tmp_path / "run.mcap", tf=True)
    describe(tmp_path, pose_topic=None, tf=["map", "cam_optical"])
    (sequence,) = read_sequences(tmp_path, "rosbag", "train")
    assert len(sequence) == 8 and sequence.name == f"{tmp_path.name}/run"
    torch.testing.assert_close(sequence.positions[3], torch.tensor([3.0, 0.0, 0.5], dtype=torch.float64))
    half = np.sqrt(0.5)
    torch.testing.assert_close(sequence.quaternions[3], torch.tensor([half, half, 0, 0], dtype=torch.float64))


def test_images_without_a_pose_within_the_tolerance_are_left_out_and_listed(tmp_path, caplog):
    path = bag(tmp_path / "run.mcap")
    # Drop the poses of images 2 and 5: rewrite the bag without them.
    store, found = typestore(), read_back(path)
    path.unlink()
    with McapWriter(path) as writer:
        for (time, pose), (_, image) in zip(found["/gt/pose"], found["/cam/image"]):
            if pose.pose.position.x not in (2.0, 5.0):
                writer.write("/gt/pose", ros_messages.POSE, time, pose)
            writer.write("/cam/image", ros_messages.IMAGE, time, image)
    describe(tmp_path)
    with caplog.at_level("WARNING"):
        (sequence,) = read_sequences(tmp_path, "rosbag", "test")
    assert sequence.positions[:, 0].tolist() == [0.0, 1.0, 3.0, 4.0, 6.0, 7.0]
    assert "2 images on /cam/image have no pose within 0.02 s" in caplog.text
    assert "1700000000.200 s, 1700000000.500 s" in caplog.text


def test_a_missing_topic_lists_the_topics_the_bag_has(tmp_path):
    bag(tmp_path / "run.mcap")
    describe(tmp_path, image_topic="/camera/image_raw")
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "run.mcap: no topic /camera/image_raw",
               "/cam/image (sensor_msgs/msg/Image)", "/gt/pose (geometry_msgs/msg/PoseStamped)")


def test_an_image_encoding_vipr_cannot_read_is_named(tmp_path):
    bag(tmp_path / "run.mcap", encoding="32FC1")
    describe(tmp_path)
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "/cam/image has image encoding '32FC1'")


def test_poses_that_never_meet_the_images_give_both_time_spans(tmp_path):
    bag(tmp_path / "run.mcap", poses_offset_s=100.0)
    describe(tmp_path)
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"),
               "the poses on /gt/pose (1700000100.000–1700000100.700 s) never come within 0.02 s",
               "images on /cam/image (1700000000.000–1700000000.700 s)")


def test_a_truncated_bag_names_the_file_and_how_far_it_reads(tmp_path):
    path = bag(tmp_path / "run.mcap")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    describe(tmp_path)
    message = data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "run.mcap: truncated",
                         f"of {len(data) * 2 // 3} bytes")
    assert "messages" in message
    assert not list((tmp_path / ".vipr-cache" / "bags").glob("*"))  # no half-extracted frames stay


def test_a_bad_description_is_one_line_naming_the_key(tmp_path):
    bag(tmp_path / "run.mcap")
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "no rosbag.yaml")
    (tmp_path / "rosbag.yaml").write_text(yaml.safe_dump({"cameras": [{"image_topic": "/cam/image"}],
                                                          "splits": {"train": ["run.mcap"]}}))
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "give one pose source")
    assert len(read_sequences(describe(tmp_path), "rosbag", "train")[0]) == 8
    (tmp_path / "rosbag.yaml").write_text(yaml.safe_dump({"cameras": [{"image_topic": "/cam/image",
                                                                       "pose_topic": "/gt/pose"}],
                                                          "splits": {"train": ["gone.mcap"]}}))
    data_error(lambda: read_sequences(tmp_path, "rosbag", "train"), "splits.train: gone.mcap does not exist")


def test_a_bag_written_as_it_comes_reads_at_any_point(tmp_path):
    """A killed writer leaves what every pwrite put in the file: copy it while still open."""
    store = typestore()
    writer = McapWriter(tmp_path / "poses.mcap")
    for index in range(5):
        writer.write("/vipr/pose", ros_messages.POSE, T0 + index,
                     ros_messages.pose_stamped(store, T0 + index, "map", [index, 0, 0], [1, 0, 0, 0]))
        shutil.copy(writer.path, tmp_path / f"snapshot-{index}.mcap")
    for index in range(5):
        poses = read_back(tmp_path / f"snapshot-{index}.mcap")["/vipr/pose"]
        assert [pose.pose.position.x for _, pose in poses] == list(range(index + 1))
    writer.close()


def test_the_pipeline_trains_every_stage_on_bags_and_predict_gives_its_poses_into_a_bag(bag_pipeline, bag_root,
                                                                                       synthetic_root, tmp_path):
    """The round trip: bags → vipr pipeline → report; vipr predict --bag on the test bag → a bag whose
    /vipr/pose holds the report's test predictions of the online PE, stamped with the images' stamps,
    and the poses predict gives on the same frames as an image folder."""
    import json

    from vipr.orchestration.cli import main

    report = json.loads((bag_pipeline / "report.json").read_text())
    assert {"apr", "vipr_paper", "pe_online", "fusion_ekf"} <= set(report["methods"])
    assert (bag_pipeline / "dataset.yaml").read_text().count("format: rosbag") == 1
    checkpoint = str(bag_pipeline / "pe_online" / "checkpoints" / "last.ckpt")
    out = tmp_path / "poses.mcap"
    assert main(["predict", "--pe_checkpoint", checkpoint, "--bag", str(bag_root / "warehouse" / "seq-03.mcap"),
                 "--image_topic", "/cam0/image_raw", "--out", str(out), "--out", str(tmp_path / "poses.csv")]) == 0
    assert main(["predict", "--pe_checkpoint", checkpoint, "--images", str(synthetic_root / "warehouse" / "seq-03"),
                 "--out", str(tmp_path / "folder.mcap")]) == 0
    topics = read_back(out)
    assert sorted(topics) == ["/tf", "/vipr/path", "/vipr/pose"]
    poses = topics["/vipr/pose"]

    def values(found):
        return np.array([[p.pose.pose.position.x, p.pose.pose.position.y, p.pose.pose.position.z,
                          p.pose.pose.orientation.w, p.pose.pose.orientation.x, p.pose.pose.orientation.y,
                          p.pose.pose.orientation.z] for _, p in found])

    got = values(poses)
    np.testing.assert_array_equal(got, values(read_back(tmp_path / "folder.mcap")["/vipr/pose"]))
    frames = np.loadtxt(tmp_path / "poses.csv", delimiter=",", skiprows=1, usecols=1).astype(int)
    assert len(frames) == len(poses)
    images = read_back(bag_root / "warehouse" / "seq-03.mcap")["/cam0/image_raw"]
    stamps = [ros_messages.stamp_ns(image.header) for _, image in images]
    assert [time for time, _ in poses] == [stamps[frame] for frame in frames]
    assert all(ros_messages.stamp_ns(p.header) == time for time, p in poses)
    assert all(p.pose.covariance[0] > 0 for _, p in poses)  # the online PE's position variance
    assert len(topics["/tf"]) == len(poses) and len(topics["/vipr/path"][-1][1].poses) <= len(poses)
    # The report's test predictions (6 decimals in the CSV); the offline pass has no window for the last frames.
    predicted = np.loadtxt(bag_pipeline / "pe_online" / "predictions" / "test.csv", delimiter=",", skiprows=1,
                           usecols=range(1, 9))
    by_frame = dict(zip(frames.tolist(), got))
    assert len(predicted) >= len(got) - 2
    np.testing.assert_allclose(np.stack([by_frame[int(frame)] for frame in predicted[:, 0]]), predicted[:, 1:],
                               rtol=0, atol=1e-5)


def test_predict_from_a_bag_refuses_a_missing_topic_in_one_line(bag_root, tmp_path, capsys):
    from vipr.orchestration.cli import main

    assert main(["predict", "--pe_checkpoint", str(tmp_path / "none.ckpt"), "--bag",
                 str(bag_root / "warehouse" / "seq-03.mcap"), "--image_topic", "/camera/image",
                 "--out", str(tmp_path / "p.mcap")]) == 2
    error = capsys.readouterr().err
    assert "no topic /camera/image" in error and "/cam0/image_raw (sensor_msgs/msg/Image)" in error
    assert "Traceback" not in error
    assert main(["predict", "--pe_checkpoint", str(tmp_path / "none.ckpt"), "--bag",
                 str(bag_root / "warehouse" / "seq-03.mcap"), "--out", str(tmp_path / "p.mcap")]) == 2
    assert "give --image_topic" in capsys.readouterr().err


class WebSocket:
    """The least of a WebSocket client (RFC 6455) that the Foxglove protocol needs: text frames out
    (masked, as a client must), text and binary frames in."""

    def __init__(self, port: int, timeout: float = 60.0):
        import socket
        import time

        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                           "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        response = b""
        while b"\r\n\r\n" not in response:
            response += self.sock.recv(1)
        assert response.startswith(b"HTTP/1.1 101"), response

    def _exact(self, count: int) -> bytes:
        data = b""
        while len(data) < count:
            chunk = self.sock.recv(count - len(data))
            assert chunk, "the server closed the connection"
            data += chunk
        return data

    def receive(self) -> tuple[int, bytes]:
        import struct

        first, second = self._exact(2)
        length = second & 0x7F
        if length == 126:
            (length,) = struct.unpack(">H", self._exact(2))
        elif length == 127:
            (length,) = struct.unpack(">Q", self._exact(8))
        return first & 0x0F, self._exact(length)

    def send_text(self, text: str) -> None:
        import os
        import struct

        data, mask = text.encode(), os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(byte ^ mask[index % 4] for index, byte in enumerate(data)))


def test_predict_serves_a_live_view_to_foxglove_on_localhost(bag_pipeline, bag_root):
    """vipr predict --foxglove: a client on 127.0.0.1 sees the channels advertised and, once it
    subscribes to /vipr/pose, one message per pose (the run waits for it with --foxglove_wait_s)."""
    import json
    import struct
    import threading

    from vipr.orchestration.cli import main

    port = free_port()
    checkpoint = str(bag_pipeline / "pe_online" / "checkpoints" / "last.ckpt")
    codes = []
    run = threading.Thread(target=lambda: codes.append(main([
        "predict", "--pe_checkpoint", checkpoint, "--bag", str(bag_root / "warehouse" / "seq-03.mcap"),
        "--image_topic", "/cam0/image_raw", "--out", str(bag_root.parent / "live.tum"), "--foxglove",
        "--foxglove_port", str(port), "--foxglove_wait_s", "60"])))
    run.start()
    client = WebSocket(port)
    channels = {}
    while "/vipr/pose" not in channels:
        opcode, data = client.receive()
        if opcode == 1 and json.loads(data).get("op") == "advertise":
            channels.update({channel["topic"]: channel for channel in json.loads(data)["channels"]})
    client.send_text(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/vipr/pose"]["id"]}]}))
    received = 0
    while received < 38:  # every pose of the 40-frame test sequence (latency 1: frames 1 … 38)
        opcode, data = client.receive()
        if opcode == 2 and data[0] == 0x01 and struct.unpack("<I", data[1:5])[0] == 7:
            received += 1
    run.join(timeout=120)
    assert codes == [0]
    assert channels["/vipr/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert {"/vipr/image", "/vipr/path", "/tf"} <= set(channels)
    assert len((bag_root.parent / "live.tum").read_text().splitlines()) == 39


def test_a_rigs_cameras_recorded_together_are_one_bag_and_one_run(synthetic_root, tmp_path):
    from dataclasses import replace

    (test,) = read_seven_scenes(synthetic_root, "test", None)
    (train, _) = read_seven_scenes(synthetic_root, "train", None)
    rig = [replace(sequence, name=f"{sequence.name}-{camera}", camera=camera, metadata={"run": run})
           for sequence, run in ((train, "train-run"), (test, "test-run")) for camera in ("left", "right")]
    out = write_bag_dataset(rig[:2], rig[2:], tmp_path / "rig")
    assert sorted(path.name for path in (out / "warehouse").iterdir()) == ["test-run.mcap", "train-run.mcap"]
    streams = read_sequences(out, "rosbag", "test")
    assert [(stream.name, stream.camera, stream.metadata["run"]) for stream in streams] == [
        ("warehouse/test-run/left", "left", "warehouse/test-run"), ("warehouse/test-run/right", "right", "warehouse/test-run")]
    torch.testing.assert_close(streams[1].positions, test.positions, rtol=0, atol=1e-12)
