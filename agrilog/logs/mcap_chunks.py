"""Read an indexed MCAP's chunks ahead on a thread pool, in log-time order.

The mcap reader decompresses one chunk after the other on the caller's thread; on a LiDAR log
that decompression is most of the reading (zstd at 4 MiB a chunk). Decompression releases the
GIL, so here several chunks are read (`os.pread`, safe across threads) and broken up by the
mcap library's own `Chunk.read` and `breakup_chunk` on worker threads, a bounded number ahead
of the consumer, and their messages come back in the order the mcap reader gives.

That order is cheap to keep only where the chunks follow each other in time (what every
recorder writes): each chunk starts no earlier than every chunk before it ends. `chunk_plan`
returns None otherwise, and the caller falls back to the mcap reader's own merge.

The messages come back as views into their decompressed chunk, not copies. The library's
`breakup_chunk` copies each one out (4.7 GB for a 10-minute OS1-16 log), and that pattern of
large short-lived buffers made glibc trim and refault its heap: 2.8 million page faults and
twice the CPU for the same chunks. The records are still read by the library's own
`Chunk.read` and `Message.read`, over a stream whose reads are slices.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor

import lz4.frame
import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, Message, MessageIndex
from mcap.summary import Summary

RECORD_PREFIX = 1 + 8  # opcode and record length before a chunk's fields


class DamagedChunkError(Exception):
    """A chunk that cannot be read, or whose records fail the CRC its writer recorded."""

    def __init__(self, index: ChunkIndex, reason: str) -> None:
        super().__init__(f"the chunk at byte {index.chunk_start_offset} {reason}")
        self.index = index


def default_workers() -> int:
    """Threads that decompress: the cores, up to 4 (beyond that the consumer is the limit)."""
    return max(1, min(4, os.cpu_count() or 1))


def chunk_plan(summary: Summary, channel_ids: set[int]) -> list[ChunkIndex] | None:
    """The chunks that may hold `channel_ids`, in file-time order; None where chunks overlap."""
    chunks = sorted(
        summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)
    )
    if not chunks:
        return None
    latest_end, latest_offset = -1, -1
    for chunk in chunks:
        if chunk.message_start_time < latest_end or (
            chunk.message_start_time == latest_end and chunk.chunk_start_offset < latest_offset
        ):
            return None  # overlapping chunks: their messages interleave
        latest_end = max(latest_end, chunk.message_end_time)
        latest_offset = chunk.chunk_start_offset
    return [
        chunk
        for chunk in chunks
        # Without message indexes, which channels a chunk holds is known only once it is read.
        if not chunk.message_index_offsets or channel_ids & chunk.message_index_offsets.keys()
    ]


class _Slices:
    """A binary stream over a buffer whose reads are views into it (as BytesIO's, uncopied)."""

    def __init__(self, buffer: bytes) -> None:
        self._view = memoryview(buffer)
        self._at = 0

    def read(self, n: int = -1) -> memoryview:
        end = len(self._view) if n < 0 else self._at + n
        piece = self._view[self._at : end]
        self._at += len(piece)
        return piece


def _decompressed(chunk: Chunk) -> bytes:
    """A chunk's records, as the mcap reader decompresses them."""
    if chunk.compression == "zstd":
        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise UnsupportedCompressionError(chunk.compression)


def _chunk_messages(
    fd: int, size: int, index: ChunkIndex, channel_ids: set[int]
) -> list[tuple[int, int, memoryview]]:
    """(channel id, log time, data view) of one chunk's wanted messages, sorted by log time."""
    start = index.chunk_start_offset + RECORD_PREFIX
    length = max(0, min(index.chunk_length - RECORD_PREFIX, size - start))
    record = os.pread(fd, length, start) if length else b""
    if len(record) < index.chunk_length - RECORD_PREFIX:
        raise EndOfFile()  # the index points past the end of the file
    try:
        chunk = Chunk.read(ReadDataStream(_Slices(record)))
        data = _decompressed(chunk)
    except UnsupportedCompressionError:
        raise
    except Exception as err:  # zstd, lz4 and record errors alike: the bytes are damaged
        raise DamagedChunkError(index, f"does not decompress ({err})") from err
    # A flipped byte can decompress fine: the CRC tells (isa-l's, 4x zlib's: 2-3 % of ingest).
    if chunk.uncompressed_crc and crc32(data) != chunk.uncompressed_crc:
        raise DamagedChunkError(index, "fails its CRC check")
    stream = ReadDataStream(_Slices(data))
    found = []
    try:
        while stream.count < len(data):  # breakup_chunk's walk, keeping only the messages
            opcode, length = stream.read1(), stream.read8()
            if opcode == Opcode.MESSAGE:
                message = Message.read(stream, length)
                if message.channel_id in channel_ids:
                    found.append((message.channel_id, message.log_time, message.data))
            else:
                stream.read(length)
    except Exception as err:
        raise DamagedChunkError(index, f"holds a damaged record ({err})") from err
    found.sort(key=lambda m: m[1])  # stable: equal times keep their order in the chunk
    return found


def indexed_counts(fd: int, index: ChunkIndex) -> dict[int, int] | None:
    """Messages per channel of a chunk, from its message indexes (None where they are unread).

    The indexes follow the chunk outside its compressed records, so a chunk whose records are
    damaged still tells how many messages of each channel it held.
    """
    if not index.message_index_offsets:
        return None
    start = min(index.message_index_offsets.values())
    raw = os.pread(fd, index.message_index_length, start)
    stream = ReadDataStream(_Slices(raw))
    counts: dict[int, int] = {}
    try:
        while stream.count < len(raw):
            opcode, length = stream.read1(), stream.read8()
            end = stream.count + length
            if opcode != Opcode.MESSAGE_INDEX:
                return None
            entry = MessageIndex.read(stream)
            if stream.count != end:
                return None
            counts[entry.channel_id] = counts.get(entry.channel_id, 0) + len(entry.records)
    except Exception:  # damaged too: the counts are unknown, not zero
        return None
    return counts


def read_ahead(
    fd: int,
    size: int,
    plan: list[ChunkIndex],
    channel_ids: set[int],
    *,
    workers: int | None = None,
    ahead: int | None = None,
    skipped: list[DamagedChunkError] | None = None,
) -> Iterator[tuple[int, int, memoryview]]:
    """Yield (channel id, log time, data) of the planned chunks, `ahead` chunks in flight.

    An error in a chunk is raised where that chunk's messages would have come, after every
    message of the chunks before it; with a `skipped` list, a damaged chunk goes there instead
    and the chunks after it are read on.
    """
    workers = workers or default_workers()
    ahead = ahead or 2 * workers
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mcap-chunks")
    inflight: deque[Future] = deque()
    todo = iter(plan)
    try:
        for index in todo:
            inflight.append(pool.submit(_chunk_messages, fd, size, index, channel_ids))
            if len(inflight) >= ahead:
                break
        while inflight:
            try:
                messages = inflight.popleft().result()
            except DamagedChunkError as damage:
                if skipped is None:
                    raise
                skipped.append(damage)
                messages = []
            nxt = next(todo, None)
            if nxt is not None:
                inflight.append(pool.submit(_chunk_messages, fd, size, nxt, channel_ids))
            yield from messages
    finally:
        for future in inflight:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
