"""Open robot logs of any common format behind one small interface.

- ROS 1 bags: `rosbags.rosbag1.Reader`.
- rosbag2 directories (sqlite3 or mcap storage) and lone `.db3` files: `rosbags.rosbag2.Reader`.
- MCAP files, ROS 2 (cdr) or ROS 1 profile: the `mcap` reader (`agrilog.logs.mcap_source`),
  which can also salvage the messages that precede damage in a truncated file.

What the backends share (the topic record, the protocol, the per-log typestore) is in
`agrilog.logs.backend`.
"""

from __future__ import annotations

import heapq
import queue
import re
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.rosbag1 import ReaderError as Bag1Error
from rosbags.rosbag2 import Reader as Bag2Reader
from rosbags.rosbag2 import ReaderError as Bag2Error

from agrilog.errors import LogReadError
from agrilog.logs.backend import (
    LogSource,
    MessageTypes,
    TopicInfo,
    normalize_msgtype,
    two_types,
)
from agrilog.logs.mcap_source import McapSource
from agrilog.manifest import output_kind_of

MCAP_MAGIC = b"\x89MCAP0\r\n"
BAG_MAGIC = b"#ROSBAG V2.0"
SQLITE_MAGIC = b"SQLite format 3\x00"


@dataclass(frozen=True, slots=True)
class RawMessage:
    """A serialized message and where it came from."""

    topic: str
    log_time_ns: int
    data: bytes | memoryview
    source: int  # index of the LogSource in a LogSet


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
            if "database files are missing" in str(err):
                raise _FilesMissingError(path, _reader_message(err)) from err
            raise LogReadError(path, _reader_message(err)) from err
        except (OSError, KeyError, ValueError) as err:
            raise LogReadError(path, f"cannot be read as {fmt} ({err})") from err
        self._types = MessageTypes(ros_version)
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
            types = list(dict.fromkeys(normalize_msgtype(c.msgtype) for c in conns))
            if len(types) > 1:
                problem = two_types(types)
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
        return self._types.decode(self.path, topic, raw, msgtype)

    def close(self) -> None:
        self._reader.close()


class _FilesMissingError(LogReadError):
    """A rosbag2 directory whose metadata.yaml names storage files it does not hold.

    Not a recording cut short: reading the files it holds would leave the rest out unsaid.
    """


def _reader_message(err: Exception) -> str:
    text = " ".join(str(a) for a in err.args) or type(err).__name__
    if "not indexed" in text:
        return "ROS 1 bag is not indexed (was the recording interrupted?); run `rosbag reindex` on it first"
    if "database files are missing" in text:  # rosbags lists them after a colon
        missing = ", ".join(Path(p).name for p in re.findall(r"'([^']+)'", text)) or "its files"
        return f"metadata.yaml names {missing}, which the directory lacks (copied in part?)"
    if "Could not load YAML" in text:  # the parser's report: a context, the problem, a snippet
        return _yaml_problem(text)
    if "Invalid bag metadata" in text:  # an empty or foreign metadata.yaml: its Python error
        return "its metadata.yaml is empty or not a rosbag2 bag's (no rosbag2_bagfile_information)"
    if "metadata key is missing" in text:
        key = ", ".join(re.findall(r"KeyError\('([^']+)'\)", text)) or "a key"
        return f"its metadata.yaml lacks {key}: not a whole rosbag2 metadata file"
    if "index looks damaged" in text:  # rosbags quotes the args tuple of its own error
        detail = "; ".join(re.findall(r"'([^']+)'", text)) or "unreadable"
        return (
            f"the bag's index is damaged ({detail}): a cut or interrupted copy? "
            "`rosbag reindex` rebuilds it where the messages are whole"
        )
    if isinstance(err, Bag1Error) and ("Could not read" in text or "could not be read" in text):
        return f"a ROS 1 bag whose records do not read ({text.rstrip('.')}): damaged or not a bag"
    return " ".join(text.split())  # one line, whatever the reader's words


def _yaml_problem(text: str) -> str:
    """The several lines rosbags gives of a metadata.yaml that does not parse, as one line.

    The parser's own words name a buffer ("<unicode string>") and draw a caret under the line;
    the line and column, and its last complaint, are what a user needs to mend the file.
    """
    marks = re.findall(r"line (\d+), column (\d+)", text)  # the last one: the problem's
    where = f"line {marks[-1][0]}, column {marks[-1][1]}: " if marks else ""
    head, _, detail = text.partition("\n")
    said = [line.strip() for line in detail.splitlines() if line and not line[0].isspace()]
    what = said[-1] if said else head.rpartition(": ")[2].strip()
    part = "" if "offered_qos_profiles" not in head else "'s offered_qos_profiles"
    return f"its metadata.yaml{part} is not valid YAML ({where}{what})"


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
        return McapSource(path, salvage=salvage)
    try:
        return _RosbagsSource(path, fmt)
    except LogReadError as err:
        if not salvage:
            raise
        raise LogReadError(path, f"{err.reason} (--salvage reads damaged MCAP only)") from err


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
                    mixed = two_types([old.msgtype, info.msgtype])
                    problem = mixed if old.msgtype != info.msgtype else old.problem or info.problem
                    merged[topic] = TopicInfo(
                        topic,
                        old.msgtype,
                        old.count + info.count,
                        old.decodable and info.decodable and not problem,
                        problem,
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


def _log_folders_in(directory: Path) -> list[str]:
    """The subfolders of `directory` that are logs or hold some (recordings side by side).

    A link back up the tree (`up -> ..`) is no recording of its own: `ingest --each` does
    not follow it either.
    """
    here = directory.resolve()
    return sorted(
        sub.name
        for sub in directory.iterdir()
        if sub.is_dir()
        and sub.resolve() not in (here, *here.parents)
        and (
            (sub / "metadata.yaml").is_file() or any(any(sub.glob(g)) for g in ("*.mcap", "*.bag"))
        )
    )


def no_log_in(directory: Path) -> LogReadError:
    """The refusal of a directory that holds no log, saying what it is instead.

    What agrilog wrote it as, if it did; or the logs its subfolders hold, one run each.
    """
    made = output_kind_of(directory)
    what = f" (it is an agrilog {made} directory, not a log)" if made else ""
    below = [] if made or not directory.is_dir() else _log_folders_in(directory)
    if below:
        shown = ", ".join(below[:3]) + (f" and {len(below) - 3} more" if len(below) > 3 else "")
        what = (
            f"; its subfolders hold {len(below)} logs ({shown}): name one, or ingest them "
            "with --each, a run each"
        )
    return LogReadError(
        directory, f"directory holds no metadata.yaml, .mcap, .bag or .db3 file{what}"
    )


def open_logs(paths: Iterable[Path], *, salvage: bool = False) -> LogSet:
    """Open the logs of one run; a directory of split MCAP files without metadata is expanded."""
    expanded: list[Path] = []
    for path in (Path(p) for p in paths):
        if path.is_dir() and not (path / "metadata.yaml").exists():
            parts = (
                sorted(path.glob("*.mcap"))
                or sorted(path.glob("*.bag"))
                or sorted(path.glob("*.db3"))
            )
            if not parts:
                raise no_log_in(path)
            expanded.extend(parts)
        else:
            expanded.append(path)
    if not expanded:
        raise LogReadError(Path(), "no log given")
    sources: list[LogSource] = []
    try:
        for path in expanded:
            try:
                sources.append(open_source(path, salvage=salvage))
            except LogReadError as err:
                # A rosbag2 directory of MCAP files that rosbags cannot open (a recording cut
                # short): its files read as MCAP, which names the damage and can --salvage it.
                parts = sorted(path.glob("*.mcap")) if path.is_dir() else []
                if not parts or isinstance(err, _FilesMissingError):
                    raise
                sources.extend(open_source(part, salvage=salvage) for part in parts)
    except BaseException:
        for source in sources:
            source.close()
        raise
    return LogSet(sources)
