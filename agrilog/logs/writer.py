"""Write ROS messages with the official writers: mcap for MCAP, rosbags for bags.

The simulator and `agrilog export` both write their logs through here.

Formats: `mcap` (ROS 2 CDR in a zstd-chunked MCAP file), `mcap-ros1` (the ROS 1 profile of MCAP),
`ros1` (a .bag) and `rosbag2` (a directory with sqlite3 or mcap storage).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Protocol

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer

from agrilog import __version__
from agrilog.logs.messages import MessageFactory

LogFormat = Literal["mcap", "mcap-ros1", "ros1", "rosbag2"]
LOG_FORMATS: tuple[str, ...] = ("mcap", "mcap-ros1", "ros1", "rosbag2")


def log_path(out_dir: Path, fmt: LogFormat) -> Path:
    """Where `agrilog simulate` puts the log of a given format inside its output directory."""
    return (
        out_dir
        / {"mcap": "run.mcap", "mcap-ros1": "run.mcap", "ros1": "run.bag", "rosbag2": "run"}[fmt]
    )


def ros_version_of(fmt: LogFormat) -> int:
    """ROS 1 or ROS 2 serialization for a format."""
    return 1 if fmt in ("ros1", "mcap-ros1") else 2


class LogWriter(Protocol):
    """What the simulator needs of a log writer."""

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic and its message type before writing to it."""

    def write(self, topic: str, log_time_ns: int, payload: bytes | memoryview) -> None:
        """Append one serialized message."""

    def close(self) -> None:
        """Finish the file (index, summary)."""


class _Mcap:
    def __init__(self, path: Path, factory: MessageFactory) -> None:
        self._stream = path.open("wb")
        self._writer = McapWriter(
            self._stream, chunk_size=4 << 20, compression=CompressionType.ZSTD
        )
        ros1 = factory.ros_version == 1
        self._writer.start(profile="ros1" if ros1 else "ros2", library=f"agrilog {__version__}")
        self._factory = factory
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence = 0

    def add_topic(self, topic: str, msgtype: str) -> None:
        ros1 = self._factory.ros_version == 1
        if msgtype not in self._schemas:
            name = msgtype.replace("/msg/", "/") if ros1 else msgtype
            self._schemas[msgtype] = self._writer.register_schema(
                name=name,
                encoding="ros1msg" if ros1 else "ros2msg",
                data=self._factory.msgdef(msgtype).encode(),
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic,
            message_encoding="ros1" if ros1 else "cdr",
            schema_id=self._schemas[msgtype],
        )

    def write(self, topic: str, log_time_ns: int, payload: bytes | memoryview) -> None:
        self._sequence += 1
        self._writer.add_message(
            self._channels[topic],
            log_time=log_time_ns,
            data=bytes(payload),
            publish_time=log_time_ns,
            sequence=self._sequence,
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (string keys and values), which viewers list with the file."""
        self._writer.add_metadata(name, data)

    def close(self) -> None:
        self._writer.finish()
        self._stream.close()


class _Bag1:
    def __init__(self, path: Path, factory: MessageFactory) -> None:
        self._writer = Bag1Writer(path)
        self._writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
        self._writer.open()
        self._factory = factory
        self._connections: dict[str, object] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        self._connections[topic] = self._writer.add_connection(
            topic,
            msgtype,
            typestore=self._factory.typestore,
            latching=1 if topic == "/tf_static" else None,
        )

    def write(self, topic: str, log_time_ns: int, payload: bytes | memoryview) -> None:
        self._writer.write(self._connections[topic], log_time_ns, bytes(payload))

    def close(self) -> None:
        self._writer.close()


class _Bag2:
    def __init__(self, path: Path, factory: MessageFactory, storage: str) -> None:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Bag2Writer(path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._factory = factory
        self._connections: dict[str, object] = {}

    def add_topic(self, topic: str, msgtype: str) -> None:
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._factory.typestore
        )

    def write(self, topic: str, log_time_ns: int, payload: bytes | memoryview) -> None:
        self._writer.write(self._connections[topic], log_time_ns, payload)

    def close(self) -> None:
        self._writer.close()


def open_log_writer(
    path: Path, fmt: LogFormat, factory: MessageFactory, storage: str = "sqlite3"
) -> LogWriter:
    """Open the writer of a format; the caller closes it."""
    if fmt in ("mcap", "mcap-ros1"):
        return _Mcap(path, factory)
    if fmt == "ros1":
        return _Bag1(path, factory)
    return _Bag2(path, factory, storage)
