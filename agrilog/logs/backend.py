"""What every log backend shares: the topic record, the backend protocol, the typestore.

Messages are deserialized with a rosbags typestore grown per log from the definitions the log
carries; a type whose definition is missing or unparsable makes only its own topic undecodable
(reported by `inspect`), never the whole log.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from agrilog.errors import MessageDecodeError

_DEF_SEPARATOR = "=" * 80 + "\n"
CLOUD_MSGTYPE = "sensor_msgs/msg/PointCloud2"
SALVAGED_NO_CLOUD = "salvaged no complete cloud"
KNOWN_COMPRESSIONS = ("", "lz4", "zstd")


def normalize_msgtype(name: str) -> str:
    """`sensor_msgs/PointCloud2` and `sensor_msgs/msg/PointCloud2` -> the latter."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


# What the readers, decompressors and deserializers raise on damaged bytes: McapError, struct and
# Unicode errors (ValueError), EOFError, zstd and lz4 errors, and whatever a corrupt length makes
# of the rest. At this boundary with untrusted input every one means "damaged".
DAMAGE = Exception


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log, as reported by its index or a scan."""

    topic: str
    msgtype: str
    count: int
    decodable: bool
    problem: str = ""


def two_types(msgtypes: list[str]) -> str:
    """The problem of a topic recorded with more than one message type (one of them is read)."""
    return (
        f"recorded with {len(msgtypes)} message types ({', '.join(msgtypes)}); agrilog reads "
        "one type a topic: record them on separate topics"
    )


class LogSource(Protocol):
    """What every log backend offers."""

    path: Path
    format: str
    salvaged: str

    def topics(self) -> dict[str, TopicInfo]:
        """Topics with their types and counts."""

    def time_range(self) -> tuple[int, int] | None:
        """First and last log time (ns), or None for an empty log."""

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        """Yield (topic, log_time_ns, raw) of the given topics in log-time order."""

    def deserialize(self, topic: str, raw: bytes | memoryview) -> Any:
        """Decode one raw message of `topic`."""

    def close(self) -> None:
        """Release the file."""


class MessageTypes:
    """A typestore grown one definition at a time, remembering what failed and why."""

    def __init__(self, ros_version: int) -> None:
        self.store: Typestore = get_typestore(Stores.EMPTY)
        self.ros_version = ros_version
        self.failed: dict[str, str] = {}
        fallback = Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE
        self._fallback = get_typestore(fallback)

    def add(self, msgtype: str, text: str, encoding: str) -> None:
        """Register `msgtype` from the definition the log carries (msg or idl text)."""
        if msgtype in self.store.types or msgtype in self.failed:
            return
        try:
            if not text.strip():
                raise ValueError("the log carries no definition for it")
            if encoding.endswith("idl"):
                types: dict = {}
                if text.startswith(f"{_DEF_SEPARATOR}IDL: "):
                    for block in text.split(_DEF_SEPARATOR)[1:]:
                        types.update(get_types_from_idl(block.split("\n", 1)[1]))
                else:
                    types = get_types_from_idl(text)
            else:
                types = get_types_from_msg(text, msgtype)
            self.store.register(types)
        except Exception as err:
            if msgtype in self._fallback.types:
                self._register_fallback()
                return
            # The parser's message can quote the whole definition: its first line is enough.
            reason = " ".join(str(err).split())
            reason = reason if len(reason) <= 80 else reason[:77] + "..."
            self.failed[msgtype] = f"definition of {msgtype} unusable ({reason})"

    def add_known(self, msgtype: str) -> None:
        """For logs without definitions: take the type from the standard store if it is there."""
        if msgtype in self._fallback.types:
            self._register_fallback()
        else:
            self.failed.setdefault(
                msgtype, f"{msgtype} is not a standard type and the log has no definition"
            )

    def _register_fallback(self) -> None:
        missing = {
            k: v for k, v in self._fallback.fielddefs.items() if k not in self.store.fielddefs
        }
        self.store.register(missing)

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        """Decode one raw message of `msgtype` (ROS 1 or CDR, by the log)."""
        # A memoryview: rosbags slices off the CDR header, and slicing bytes would copy a
        # PointCloud2's whole data buffer; its arrays then view the raw message instead.
        raw = memoryview(raw)
        if self.ros_version == 1:
            return self.store.deserialize_ros1(raw, msgtype)
        return self.store.deserialize_cdr(raw, msgtype)

    def decode(self, path: Path, topic: str, raw: bytes | memoryview, msgtype: str) -> Any:
        """`deserialize`, with damaged bytes reported as the log's and topic's decode error."""
        try:
            return self.deserialize(raw, msgtype)
        except DAMAGE as err:  # rosbags' deserializers on damaged bytes raise any of many
            raise MessageDecodeError(
                f"{path}: topic {topic}: message does not decode as {msgtype} ({err})"
            ) from err
