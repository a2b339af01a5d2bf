"""The MCAP backend: ROS 2 (cdr) or ROS 1 profile, through the `mcap` reader.

It can also salvage the messages that precede damage in a truncated file.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Schema

from agrilog.errors import LogReadError
from agrilog.logs.backend import (
    CLOUD_MSGTYPE,
    DAMAGE,
    KNOWN_COMPRESSIONS,
    SALVAGED_NO_CLOUD,
    MessageTypes,
    TopicInfo,
    normalize_msgtype,
    two_types,
)
from agrilog.logs.mcap_chunks import DamagedChunkError, chunk_plan, indexed_counts, read_ahead
from agrilog.logs.salvage import scan_mcap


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

    def fileno(self) -> int:
        return self._stream.fileno()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def close(self) -> None:
        self._stream.close()


class McapSource:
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
        self._mixed: dict[str, list[str]] = {}  # topics recorded with several types: those types
        self._counts: dict[str, int] = {}
        self._range: tuple[int, int] | None = None
        self._scan: list[tuple[str, int, bytes]] | None = None
        self._in_order = True  # of a file without a summary, found by `_count_by_scan`
        schemas: dict[int, Schema] = {}
        try:
            reader = SeekingReader(self._stream)
            summary = reader.get_summary()
        except DAMAGE as err:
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
        elif self._scan is None:  # no summary section at all (it is optional): read it through
            self._count_by_scan(register=True)
        self._reader = reader if summary is not None else None
        self._summary = summary
        self._types_ready = True

    def _register(self, topic: str, encoding: str, schema: Schema | None) -> None:
        ros1 = encoding == "ros1"
        if not hasattr(self, "_types"):
            self._types = MessageTypes(1 if ros1 else 2)
        msgtype = normalize_msgtype(schema.name) if schema is not None else "(no schema)"
        if schema is None:
            self._types.failed[msgtype] = "channel without a schema"
        elif encoding not in ("cdr", "ros1"):
            self._types.failed[msgtype] = f"message encoding {encoding!r} is not ROS"
        else:
            self._types.add(msgtype, schema.data.decode("utf-8", "replace"), schema.encoding)
        if topic in self._channels and self._channels[topic][0] != msgtype:
            self._mixed.setdefault(topic, [self._channels[topic][0]]).append(msgtype)
            return  # the first type stays the topic's; the topic is marked undecodable
        self._channels[topic] = (msgtype, encoding)

    def _count_by_scan(self, *, register: bool = False) -> None:
        """Count the messages in one pass over the file; `register` its channels too (no summary).

        It also notes whether the messages lie in log-time order, as a recorder writes them:
        then a file without an index is read as a stream, else sorted in memory.
        """
        self._stream.seek(0)
        first = last = None
        self._in_order = True
        try:
            for schema, channel, message in NonSeekingReader(self._stream).iter_messages(
                log_time_order=False
            ):
                if register and channel.topic not in self._channels:
                    self._register(channel.topic, channel.message_encoding, schema)
                self._counts[channel.topic] = self._counts.get(channel.topic, 0) + 1
                self._in_order &= last is None or message.log_time >= last
                first = message.log_time if first is None else min(first, message.log_time)
                last = message.log_time if last is None else max(last, message.log_time)
        except DAMAGE as err:
            raise LogReadError(self.path, self._damage_line()) from err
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
        # The damage is a record (a chunk, say); what of it could be read is kept too.
        where = "up to the damage" if scan.damage else "up to the end"
        if clouds == 0:
            self.salvaged = f"{SALVAGED_NO_CLOUD} {where}"
        else:
            self.salvaged = (
                f"salvaged {clouds} complete cloud{'s' * (clouds > 1)} and "
                f"{len(kept) - clouds} other messages, every complete one {where}"
            )
        if scan.damage:
            self.salvaged += f": {scan.damage}"

    def topics(self) -> dict[str, TopicInfo]:
        """Topics with their types and counts."""
        failed = self._types.failed if hasattr(self, "_types") else {}
        return {
            topic: TopicInfo(
                topic,
                msgtype,
                self._counts.get(topic, 0),
                msgtype not in failed and topic not in self._mixed,
                two_types(self._mixed[topic]) if topic in self._mixed else failed.get(msgtype, ""),
            )
            for topic, (msgtype, _enc) in self._channels.items()
        }

    def time_range(self) -> tuple[int, int] | None:
        """First and last log time (ns), or None for an empty log."""
        return self._range

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        """Yield (topic, log_time_ns, raw) of the given topics in log-time order."""
        wanted = set(topics)
        if self._scan is not None:
            for topic, log_time, data in self._scan:
                if topic in wanted:
                    yield topic, log_time, data
            return
        try:
            if self._summary is None:
                yield from self._unindexed(wanted)
            else:
                yield from self._chunks_ahead(wanted)
        except DamagedChunkError as err:
            raise LogReadError(
                self.path,
                f"MCAP is damaged: {err}; pass --salvage to skip the damaged chunks "
                "(their messages are lost, and said so)",
            ) from err
        except DAMAGE as err:
            raise LogReadError(self.path, self._damage_line()) from err

    def _unindexed(self, wanted: set[str]) -> Iterator[tuple[str, int, bytes]]:
        """The messages of a file without a summary, in one pass (sorted first if need be)."""
        self._stream.seek(0)
        reader = NonSeekingReader(self._stream)
        found = (
            (channel.topic, message.log_time, message.data)
            for _schema, channel, message in reader.iter_messages(
                topics=sorted(wanted), log_time_order=False
            )
        )
        yield from found if self._in_order else sorted(found, key=lambda m: m[1])

    def _chunks_ahead(self, wanted: set[str]) -> Iterator[tuple[str, int, bytes]]:
        """The chunks decompressed on a thread pool where their order allows, else the reader's."""
        channels = self._summary.channels
        ids = {cid for cid, channel in channels.items() if channel.topic in wanted}
        plan = chunk_plan(self._summary, ids) if ids else None
        if plan is None:
            for _schema, channel, message in self._reader.iter_messages(
                topics=sorted(wanted), log_time_order=True
            ):
                yield channel.topic, message.log_time, message.data
            return
        fd = self._stream.fileno()
        skipped: list[DamagedChunkError] | None = [] if self._salvage else None
        try:
            for cid, log_time, data in read_ahead(
                fd, self._stream.size, plan, ids, skipped=skipped
            ):
                yield channels[cid].topic, log_time, data
        finally:
            if skipped:
                counts = [indexed_counts(fd, d.index) for d in skipped]
                lost: Counter[str] | None = None
                if all(c is not None for c in counts):
                    lost = Counter()
                    for c in counts:
                        lost.update({channels[i].topic: n for i, n in c.items() if i in ids})
                self.salvaged = _skipped_words(skipped, lost)

    def deserialize(self, topic: str, raw: bytes | memoryview) -> Any:
        """Decode one raw message of `topic`."""
        msgtype = self._channels[topic][0]
        return self._types.decode(self.path, topic, raw, msgtype)

    def close(self) -> None:
        """Release the file."""
        self._stream.close()


def _skipped_words(skipped: list[DamagedChunkError], lost: Counter[str] | None) -> str:
    """What `--salvage` skipped of an indexed MCAP: the log time, the messages, the damage.

    `lost`: the messages of each topic read, from the chunks' message indexes (None: unknown).
    """
    seconds = sum(d.index.message_end_time - d.index.message_start_time for d in skipped) / 1e9
    chunks = f"{len(skipped)} damaged chunk{'s' * (len(skipped) > 1)}"
    where = "; ".join(str(d) for d in skipped[:3]) + ("; ..." if len(skipped) > 3 else "")
    if lost is None:
        what = "how many is unknown: their message indexes are damaged too"
    elif lost:
        what = ", ".join(f"{n} on {topic}" for topic, n in sorted(lost.items()))
    else:
        what = "none on the topics read"
    return f"skipped {chunks}, whose {seconds:.1f} s of messages ({what}) are lost: {where}"
