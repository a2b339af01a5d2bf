"""Open robot logs of any common format behind one small interface.

- ROS 1 bags: `rosbags.rosbag1.Reader`.
- rosbag2 directories (sqlite3 or mcap storage) and lone `.db3` files: `rosbags.rosbag2.Reader`.
- MCAP files, ROS 2 (cdr) or ROS 1 profile: the `mcap` reader, which can also salvage the
  messages that precede damage in a truncated file.

Messages are deserialized with a rosbags typestore built per log from the definitions the log
carries; a type whose definition is missing or unparsable makes only its own topic undecodable
(reported by `inspect`), never the whole log.
"""

from __future__ import annotations

import heapq
import os
import queue
import re
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Schema
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.rosbag1 import ReaderError as Bag1Error
from rosbags.rosbag2 import Reader as Bag2Reader
from rosbags.rosbag2 import ReaderError as Bag2Error
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from agrilog.errors import LogReadError, MessageDecodeError
from agrilog.logs.salvage import scan_mcap

MCAP_MAGIC = b"\x89MCAP0\r\n"
BAG_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"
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
_DAMAGE = Exception


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log, as reported by its index or a scan."""

    topic: str
    msgtype: str
    count: int
    decodable: bool
    problem: str = ""


@dataclass(frozen=True, slots=True)
class RawMessage:
    """A serialized message and where it came from."""

    topic: str
    log_time_ns: int
    data: bytes | memoryview
    source: int  # index of the LogSource in a LogSet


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


class _Types:
    """A typestore grown one definition at a time, remembering what failed and why."""

    def __init__(self, ros_version: int) -> None:
        self.store: Typestore = get_typestore(Stores.EMPTY)
        self.ros_version = ros_version
        self.failed: dict[str, str] = {}
        fallback = Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE
        self._fallback = get_typestore(fallback)

    def add(self, msgtype: str, text: str, encoding: str) -> None:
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
            self.failed[msgtype] = f"definition of {msgtype} unusable ({err})"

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
        # A memoryview: rosbags slices off the CDR header, and slicing bytes would copy a
        # PointCloud2's whole data buffer; its arrays then view the raw message instead.
        raw = memoryview(raw)
        if self.ros_version == 1:
            return self.store.deserialize_ros1(raw, msgtype)
        return self.store.deserialize_cdr(raw, msgtype)


class _RosbagsSource:
    """ROS 1 bags and rosbag2 storage through the low-level rosbags readers."""

    def __init__(self, path: Path, fmt: str) -> None:
        self.path = path
        self.format = fmt
        self.salvaged = ""
        ros_version = 1 if fmt == "ros1" else 2
        try:
            self._reader = Bag1Reader(path) if ros_version == 1 else Bag2Reader(path)
            self._reader.open()
        except (Bag1Error, Bag2Error) as err:
            raise LogReadError(path, _reader_message(err)) from err
        except (OSError, KeyError, ValueError) as err:
            raise LogReadError(path, f"cannot be read as {fmt} ({err})") from err
        self._types = _Types(ros_version)
        self._by_topic: dict[str, list] = {}
        for conn in self._reader.connections:
            msgtype = normalize_msgtype(conn.msgtype)
            fmt_name = getattr(conn.msgdef.format, "name", "NONE")
            if fmt_name == "NONE" or not conn.msgdef.data:
                self._types.add_known(msgtype)
            else:
                self._types.add(msgtype, conn.msgdef.data, "idl" if fmt_name == "IDL" else "msg")
            self._by_topic.setdefault(conn.topic, []).append(conn)

    def topics(self) -> dict[str, TopicInfo]:
        out = {}
        for topic, conns in self._by_topic.items():
            msgtype = normalize_msgtype(conns[0].msgtype)
            problem = self._types.failed.get(msgtype, "")
            out[topic] = TopicInfo(
                topic, msgtype, sum(c.msgcount for c in conns), not problem, problem
            )
        return out

    def time_range(self) -> tuple[int, int] | None:
        if self._reader.message_count == 0:
            return None
        return self._reader.start_time, self._reader.end_time

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        conns = [c for t in topics for c in self._by_topic.get(t, [])]
        if not conns:
            return
        try:
            for conn, log_time, raw in self._reader.messages(connections=conns):
                yield conn.topic, log_time, raw
        except (Bag1Error, Bag2Error, OSError) as err:
            raise LogReadError(
                self.path, f"damaged while reading messages ({_reader_message(err)})"
            ) from err

    def deserialize(self, topic: str, raw: bytes | memoryview) -> Any:
        msgtype = normalize_msgtype(self._by_topic[topic][0].msgtype)
        try:
            return self._types.deserialize(raw, msgtype)
        except _DAMAGE as err:  # rosbags' deserializers on damaged bytes raise any of many
            raise MessageDecodeError(
                f"{self.path}: topic {topic}: message does not decode as {msgtype} ({err})"
            ) from err

    def close(self) -> None:
        self._reader.close()


class _ClampedFile:
    """A binary file whose read(n) asks for no more than what is left of it.

    The mcap reader reads a record's length from the file and then reads that many bytes; a
    damaged length would make it allocate up to gigabytes for a file of a few kilobytes.
    """

    def __init__(self, stream) -> None:
        self._stream = stream
        self._size = os.fstat(stream.fileno()).st_size

    @property
    def size(self) -> int:
        """The file's length in bytes."""
        return self._size

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0:
            return self._stream.read()
        return self._stream.read(max(0, min(n, self._size - self._stream.tell())))

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._stream.seek(offset, whence)

    def tell(self) -> int:
        return self._stream.tell()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def close(self) -> None:
        self._stream.close()


class _McapSource:
    """MCAP files (ROS 2 cdr or ROS 1 profile) through the mcap reader."""

    def __init__(self, path: Path, *, salvage: bool = False) -> None:
        self.path = path
        self.format = "mcap"
        self.salvaged = ""
        self._salvage = salvage
        try:
            self._stream = _ClampedFile(path.open("rb"))
        except OSError as err:
            raise LogReadError(path, f"cannot be opened ({err.strerror})") from err
        self._channels: dict[str, tuple[str, str]] = {}  # topic -> (msgtype, message encoding)
        self._counts: dict[str, int] = {}
        self._range: tuple[int, int] | None = None
        self._scan: list[tuple[str, int, bytes]] | None = None
        schemas: dict[int, Schema] = {}
        try:
            reader = SeekingReader(self._stream)
            summary = reader.get_summary()
        except _DAMAGE as err:
            if not salvage:
                raise LogReadError(path, self._damage_line()) from err
            summary = None
            self._salvage_scan()
        if summary is not None and any(
            c.compression not in KNOWN_COMPRESSIONS for c in summary.chunk_indexes
        ):  # the mcap reader would take such a chunk's bytes as uncompressed
            if not salvage:
                raise LogReadError(path, self._damage_line())
            summary = None
            self._salvage_scan()
        if summary is not None:
            schemas = summary.schemas
            for channel in summary.channels.values():
                schema = schemas.get(channel.schema_id)
                self._register(channel.topic, channel.message_encoding, schema)
            stats = summary.statistics
            if stats is not None:
                for cid, count in stats.channel_message_counts.items():
                    topic = summary.channels[cid].topic
                    self._counts[topic] = self._counts.get(topic, 0) + count
                if stats.message_count:
                    self._range = (stats.message_start_time, stats.message_end_time)
            else:
                self._count_by_scan()
        self._reader = reader if summary is not None else None
        self._types_ready = True

    def _register(self, topic: str, encoding: str, schema: Schema | None) -> None:
        ros1 = encoding == "ros1"
        if not hasattr(self, "_types"):
            self._types = _Types(1 if ros1 else 2)
        msgtype = normalize_msgtype(schema.name) if schema is not None else "(no schema)"
        if schema is None:
            self._types.failed[msgtype] = "channel without a schema"
        elif encoding not in ("cdr", "ros1"):
            self._types.failed[msgtype] = f"message encoding {encoding!r} is not ROS"
        else:
            self._types.add(msgtype, schema.data.decode("utf-8", "replace"), schema.encoding)
        self._channels[topic] = (msgtype, encoding)

    def _count_by_scan(self) -> None:
        self._stream.seek(0)
        first = last = None
        for _schema, channel, message in NonSeekingReader(self._stream).iter_messages(
            log_time_order=False
        ):
            self._counts[channel.topic] = self._counts.get(channel.topic, 0) + 1
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
        if first is not None:
            self._range = (first, last)

    def _damage_line(self) -> str:
        """What is damaged and where, and the way out."""
        damage = scan_mcap(self._stream, self._stream.size).damage
        what = str(damage) if damage else "its summary section is inconsistent"
        if self._salvage:  # the index was read, so the damage lies in data it points to
            return f"MCAP is damaged: {what}; its index is intact, so --salvage cannot read around it (try `mcap recover`)"
        return f"MCAP is damaged: {what}; pass --salvage to keep the complete messages before it"

    def _salvage_scan(self) -> None:
        """Read records in file order until the damage; keep every complete message before it."""
        scan = scan_mcap(self._stream, self._stream.size)
        kept: list[tuple[str, int, bytes]] = []
        clouds = 0
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            schema = scan.schemas.get(channel.schema_id)
            if channel.topic not in self._channels:
                self._register(channel.topic, channel.message_encoding, schema)
            kept.append((channel.topic, message.log_time, message.data))
            clouds += self._channels[channel.topic][0] == CLOUD_MSGTYPE
        kept.sort(key=lambda m: m[1])
        self._scan = kept
        for topic, _t, _d in kept:
            self._counts[topic] = self._counts.get(topic, 0) + 1
        if kept:
            self._range = (kept[0][1], kept[-1][1])
        where = f"the damage at byte {scan.damage.offset}" if scan.damage else "the end"
        if clouds == 0:
            self.salvaged = f"{SALVAGED_NO_CLOUD} before {where}"
        else:
            self.salvaged = (
                f"salvaged {clouds} complete cloud{'s' * (clouds > 1)} and "
                f"{len(kept) - clouds} other messages "
                f"before {where}"
            )
        if scan.damage:
            self.salvaged += f": {scan.damage}"

    def topics(self) -> dict[str, TopicInfo]:
        failed = self._types.failed if hasattr(self, "_types") else {}
        return {
            topic: TopicInfo(
                topic,
                msgtype,
                self._counts.get(topic, 0),
                msgtype not in failed,
                failed.get(msgtype, ""),
            )
            for topic, (msgtype, _enc) in self._channels.items()
        }

    def time_range(self) -> tuple[int, int] | None:
        return self._range

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        wanted = set(topics)
        if self._scan is not None:
            for topic, log_time, data in self._scan:
                if topic in wanted:
                    yield topic, log_time, data
            return
        try:
            for _schema, channel, message in self._reader.iter_messages(
                topics=sorted(wanted), log_time_order=True
            ):
                yield channel.topic, message.log_time, message.data
        except _DAMAGE as err:
            raise LogReadError(self.path, self._damage_line()) from err

    def deserialize(self, topic: str, raw: bytes | memoryview) -> Any:
        msgtype = self._channels[topic][0]
        try:
            return self._types.deserialize(raw, msgtype)
        except _DAMAGE as err:  # rosbags' deserializers on damaged bytes raise any of many
            raise MessageDecodeError(
                f"{self.path}: topic {topic}: message does not decode as {msgtype} ({err})"
            ) from err

    def close(self) -> None:
        self._stream.close()


def _reader_message(err: Exception) -> str:
    text = " ".join(str(a) for a in err.args) or type(err).__name__
    if "not indexed" in text:
        return "ROS 1 bag is not indexed (was the recording interrupted?); run `rosbag reindex` on it first"
    if "database files are missing" in text:  # rosbags lists them after a colon
        missing = ", ".join(Path(p).name for p in re.findall(r"'([^']+)'", text)) or "its files"
        return f"metadata.yaml names {missing}, which the directory lacks (copied in part?)"
    return text


def detect_format(path: Path) -> str:
    """'mcap', 'ros1', 'rosbag2' (directory or .db3), or raise LogReadError."""
    if not path.exists():
        raise LogReadError(path, "no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "rosbag2"
        raise LogReadError(
            path, "directory without metadata.yaml; pass its .mcap or .db3 files instead"
        )
    try:
        with path.open("rb") as stream:
            head = stream.read(16)
    except OSError as err:
        raise LogReadError(path, f"cannot be read ({err.strerror})") from err
    if not head:
        raise LogReadError(path, "file is empty")
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(BAG_MAGIC):
        return "ros1"
    if head.startswith(SQLITE_MAGIC):
        return "rosbag2"
    if path.suffix == ".db3":
        raise LogReadError(path, "not an SQLite database, which a rosbag2 .db3 file must be")
    raise LogReadError(path, "not a log agrilog knows (MCAP, ROS 1 bag, rosbag2 directory or .db3)")


def open_source(path: Path, *, salvage: bool = False) -> LogSource:
    """Open one log with the backend its content asks for."""
    path = Path(path)
    fmt = detect_format(path)
    if fmt == "mcap":
        return _McapSource(path, salvage=salvage)
    return _RosbagsSource(path, fmt)


@dataclass
class LogSet:
    """Several logs of one run, read as one stream merged in log time."""

    sources: list[LogSource]

    def topics(self) -> dict[str, TopicInfo]:
        """Topics over every log, counts added."""
        merged: dict[str, TopicInfo] = {}
        for source in self.sources:
            for topic, info in source.topics().items():
                if topic in merged:
                    old = merged[topic]
                    merged[topic] = TopicInfo(
                        topic,
                        old.msgtype,
                        old.count + info.count,
                        old.decodable and info.decodable,
                        old.problem or info.problem,
                    )
                else:
                    merged[topic] = info
        return merged

    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        """Messages of `topics` from every log, in log-time order."""
        wanted = list(topics)

        def tagged(index: int, source: LogSource) -> Iterator[RawMessage]:
            for topic, log_time, data in source.messages(wanted):
                yield RawMessage(topic, log_time, data, index)

        streams = [tagged(i, source) for i, source in enumerate(self.sources)]
        yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def prefetched(
        self, topics: Iterable[str], depth: int = 256, batch: int = 32
    ) -> Iterator[RawMessage]:
        """`messages`, read ahead on a background thread.

        Decompression (zstd, lz4, bz2) releases the GIL, so reading overlaps with the caller's
        work on the messages; `depth` bounds how many wait in memory. They travel in lists of
        `batch`, which spares a lock round trip per message.
        """
        buffer: queue.Queue = queue.Queue(maxsize=max(1, depth // batch))
        done = object()
        stop = threading.Event()

        def offer(item: object) -> bool:
            while not stop.is_set():
                try:
                    buffer.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        def pump() -> None:
            group: list[RawMessage] = []
            try:
                for message in self.messages(topics):
                    group.append(message)
                    if len(group) >= batch:
                        if not offer(group):
                            return
                        group = []
                if group and not offer(group):
                    return
                buffer.put(done)
            except BaseException as err:
                if group:  # what was read before the error still comes first
                    offer(group)
                buffer.put(err)

        reader = threading.Thread(target=pump, name="log-reader", daemon=True)
        reader.start()
        try:
            while (item := buffer.get()) is not done:
                if isinstance(item, BaseException):
                    raise item
                yield from item
        finally:
            stop.set()
            reader.join(timeout=5)

    def deserialize(self, message: RawMessage) -> Any:
        """Decode a message with the types of the log it came from."""
        return self.sources[message.source].deserialize(message.topic, message.data)

    def close(self) -> None:
        """Close every log."""
        for source in self.sources:
            source.close()

    def __enter__(self) -> LogSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_logs(paths: Iterable[Path], *, salvage: bool = False) -> LogSet:
    """Open the logs of one run; a directory of split MCAP files without metadata is expanded."""
    expanded: list[Path] = []
    for path in (Path(p) for p in paths):
        if path.is_dir() and not (path / "metadata.yaml").exists():
            parts = sorted(path.glob("*.mcap")) or sorted(path.glob("*.bag"))
            if not parts:
                raise LogReadError(path, "directory holds no metadata.yaml, .mcap or .bag file")
            expanded.extend(parts)
        else:
            expanded.append(path)
    if not expanded:
        raise LogReadError(Path(), "no log given")
    sources: list[LogSource] = []
    try:
        for path in expanded:
            sources.append(open_source(path, salvage=salvage))
    except BaseException:
        for source in sources:
            source.close()
        raise
    return LogSet(sources)
