"""A ROS 2 bag as one MCAP file that is whole after every message (docs/design.md §3, "ROS bags").

``vipr predict --bag … --out poses.mcap`` and ``vipr synth --format rosbag`` write through this.
rosbags' own writer (rosbag2.Writer) keeps messages in a 1 MiB chunk in memory and writes the
index, the footer and ``metadata.yaml`` only on ``close()``: a killed run leaves nothing a reader
opens. Here every message is one unchunked MCAP record, and each ``write`` is a single ``pwrite``
of the record followed by a fresh trailer (DataEnd record, Footer with no summary, end magic) over
the previous trailer. Whatever moment the process dies, the file on disk is a valid, unindexed
MCAP file holding every message written so far; readers scan it from the start (rosbags does, as
do the MCAP libraries that ``ros2 bag`` and Foxglove use).

Records follow the MCAP specification (https://mcap.dev/spec): opcode u8, length u64, then the
fields, little-endian; strings are u32 length + UTF-8. Messages are CDR as rosbags' typestore
serialises them, their schemas the ``ros2msg`` text the typestore generates.
"""

from __future__ import annotations

import errno
import os
import struct
from pathlib import Path

from vipr.core.errors import ConfigError
from vipr.core.files import is_disk_full, no_space

MAGIC = b"\x89MCAP0\r\n"
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _DATA_END = 0x01, 0x02, 0x03, 0x04, 0x05, 0x0F


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


# DataEnd (data-section CRC 0: not computed), Footer (no summary: readers scan), end magic.
_TRAILER = _record(_DATA_END, struct.pack("<I", 0)) + _record(_FOOTER, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def typestore():
    """rosbags' ROS 2 Humble typestore: the standard messages (sensor_msgs, geometry_msgs, nav_msgs, tf2_msgs)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ConfigError("ROS bags need the rosbags library: pip install 'vipr[ros]'") from None
    return get_typestore(Stores.ROS2_HUMBLE)


class McapWriter:
    """Append ROS 2 messages to ``path`` (a new ``.mcap`` file); topics are declared on first use.

    ``write(topic, msgtype, stamp_ns, message)`` serialises ``message`` (a typestore message object)
    and makes it durable in the file's valid state; ``close()`` closes the file (the trailer is
    already there). A full disk is a :class:`~vipr.core.errors.DiskFull` naming ``path``, and the file
    keeps every message before the one that did not fit.
    """

    def __init__(self, path: str | Path, store=None, overwrite: bool = False):
        self.path = Path(path).expanduser()
        if self.path.suffix != ".mcap":
            raise ConfigError(f"{self.path}: a ROS 2 bag written by vipr is an .mcap file")
        if self.path.exists() and not overwrite:
            raise ConfigError(f"{self.path} exists; remove it or write elsewhere")
        self.store = store or typestore()
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        self.messages = 0
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._end = 0  # where the trailer starts: the end of the data written so far
        from importlib.metadata import version

        self._append(MAGIC + _record(_HEADER, _string("ros2") + _string(f"vipr, rosbags-{version('rosbags')}")))

    def _append(self, data: bytes) -> None:
        """Write ``data`` and a new trailer over the old trailer, in one system call."""
        buffer = data + _TRAILER
        try:
            written = os.pwrite(self._fd, buffer, self._end)
            if written != len(buffer):  # a full disk may take part of a write without failing it
                raise OSError(errno.ENOSPC, "short write")
        except OSError as error:
            if not is_disk_full(error):
                raise
            # The bytes that did land are past the last complete record: put the old trailer back.
            os.ftruncate(self._fd, self._end)
            os.pwrite(self._fd, _TRAILER, self._end)
            raise no_space(self.path) from None
        self._end += len(data)

    def _channel(self, topic: str, msgtype: str) -> tuple[int, bytes]:
        """The channel id of ``topic``, and the schema and channel records to write before its first message."""
        if topic in self.channels:
            return self.channels[topic], b""
        records = b""
        if msgtype not in self.schemas:
            self.schemas[msgtype] = len(self.schemas) + 1
            text = self.store.generate_msgdef(msgtype, ros_version=2)[0].encode()
            records += _record(_SCHEMA, struct.pack("<H", self.schemas[msgtype]) + _string(msgtype)
                               + _string("ros2msg") + struct.pack("<I", len(text)) + text)
        self.channels[topic] = len(self.channels) + 1
        metadata = _string("offered_qos_profiles") + _string("")
        records += _record(_CHANNEL, struct.pack("<HH", self.channels[topic], self.schemas[msgtype]) + _string(topic)
                           + _string("cdr") + struct.pack("<I", len(metadata)) + metadata)
        return self.channels[topic], records

    def write(self, topic: str, msgtype: str, stamp_ns: int, message) -> None:
        """Append ``message`` (of ``msgtype``, e.g. ``geometry_msgs/msg/PoseStamped``) on ``topic`` at
        ``stamp_ns`` (log and publish time). Stamps must not decrease: an unindexed file is read in order."""
        channel, records = self._channel(topic, msgtype)
        data = bytes(self.store.serialize_cdr(message, msgtype))
        records += _record(_MESSAGE, struct.pack("<HIQQ", channel, self.messages, stamp_ns, stamp_ns) + data)
        self._append(records)
        self.messages += 1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "McapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
