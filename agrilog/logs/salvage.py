"""Find the damage in an MCAP file, and keep every complete message that precedes it.

The mcap library's `StreamReader` reads the file's top-level records in order; it gives up on a
chunk as a whole when the chunk is cut short or does not decompress. Here each chunk is opened
by hand, with mcap's own record classes: the bytes that decompress (all of an uncompressed
chunk, the leading frames of an lz4 or zstd one) are walked record by record, and every record
that lies whole inside them is kept. The first record that does not is "the damage", described
in words with its byte offset in the file.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader

_HEADER = 9  # opcode (1 byte) and record length (8 bytes)
_PIECE = 1 << 16  # compressed bytes fed to a decompressor at a time
_OPCODE_NAMES = {int(op): op.name.lower().replace("_", " ") for op in Opcode}
_PLAUSIBLE_LENGTH = 1 << 34  # a record longer than 16 GiB is a damaged length, not a cut file


@dataclass
class Damage:
    """Where a file stops being readable, and what is wrong there, in words."""

    offset: int
    what: str

    def __str__(self) -> str:
        return self.what


@dataclass
class ScanResult:
    """Complete messages in file order, the channels and schemas they need, and the damage."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    damage: Damage | None = None


def _record_name(opcode: int) -> str:
    return _OPCODE_NAMES.get(opcode, f"unknown (opcode 0x{opcode:02x})")


def _describe_at(stream: BinaryIO, offset: int, size: int, after_data: bool) -> Damage:
    """What is wrong with the top-level record that starts at `offset`."""
    stream.seek(offset)
    head = stream.read(_HEADER)
    if len(head) < _HEADER:
        if after_data:
            return Damage(offset, f"the file is cut short at byte {size}, before its footer")
        return Damage(offset, f"the file is cut short at byte {size}, inside a record header")
    opcode, length = head[0], int.from_bytes(head[1:], "little")
    name = _record_name(opcode)
    where = "the summary section" if after_data else "the record"
    if offset + _HEADER + length > size:
        if opcode in _OPCODE_NAMES and length < _PLAUSIBLE_LENGTH:
            section = "summary section, in the" if after_data else "data section, in the"
            return Damage(
                offset,
                f"the file is cut short at byte {size}, inside its {section} {name} record that "
                f"starts at byte {offset}",
            )
        return Damage(
            offset,
            f"{where} at byte {offset} is damaged (its length field points past the end of the file)",
        )
    return Damage(
        offset, f"{where} at byte {offset} is damaged (a {name} record that does not parse)"
    )


def _decompressed(chunk: Chunk) -> tuple[bytes, str]:
    """The bytes of a chunk that decompress, and '' or why the rest does not."""
    if chunk.compression == "":
        short = len(chunk.data) < chunk.uncompressed_size
        return chunk.data, "it is cut short" if short else ""
    if chunk.compression == "lz4":
        unpack = lz4.frame.LZ4FrameDecompressor()
        feed = unpack.decompress
    elif chunk.compression == "zstd":
        unpack = zstandard.ZstdDecompressor().decompressobj()
        feed = unpack.decompress
    else:
        return b"", f"its compression {chunk.compression!r} is not one MCAP defines"
    out = io.BytesIO()
    try:
        for at in range(0, len(chunk.data), _PIECE):
            out.write(feed(chunk.data[at : at + _PIECE]))
    except (RuntimeError, zstandard.ZstdError, ValueError):
        return out.getvalue(), f"its {chunk.compression} data does not decompress past that"
    data = out.getvalue()
    if len(data) < chunk.uncompressed_size:
        return data, "it is cut short"
    return data, ""


def _records(data: bytes) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of every record lying whole in `data`, in order."""
    stream = ReadDataStream(io.BytesIO(data))
    while len(data) - stream.count >= _HEADER:
        start = stream.count
        opcode, length = stream.read1(), stream.read8()
        if length > len(data) - stream.count:
            return
        yield start, opcode, stream.read(length) if length else b""


class _Scan:
    """One pass over a file, collecting records until the first damage."""

    def __init__(self, stream: BinaryIO, size: int) -> None:
        self.stream, self.size = stream, size
        self.result = ScanResult()

    def take(self, record: object) -> None:
        out = self.result
        if isinstance(record, Schema):
            out.schemas[record.id] = record
        elif isinstance(record, Channel):
            out.channels[record.id] = record
        elif isinstance(record, Message) and record.channel_id in out.channels:
            out.messages.append(record)

    def chunk(self, chunk: Chunk, offset: int) -> Damage | None:
        """Keep the complete records of a chunk; the damage inside it, if any."""
        data, problem = _decompressed(chunk)
        end = 0
        for start, opcode, body in _records(data):
            try:
                body_stream = ReadDataStream(io.BytesIO(body))
                if opcode == Opcode.SCHEMA:
                    record: object = Schema.read(body_stream)
                elif opcode == Opcode.CHANNEL:
                    record = Channel.read(body_stream)
                elif opcode == Opcode.MESSAGE:
                    record = Message.read(body_stream, len(body))
                else:
                    record = None
            except Exception:  # damaged bytes make the record classes raise anything
                problem = f"its record at chunk byte {start} does not parse"
                break
            self.take(record)
            end = start + _HEADER + len(body)
        else:
            if end < len(data) and not problem:
                problem = "it ends inside a record"
        if not problem:
            return None
        return Damage(offset, f"the chunk at byte {offset} is damaged ({problem})")


def scan_mcap(stream: BinaryIO, size: int) -> ScanResult:
    """Read `stream` (a seekable MCAP of `size` bytes) in file order up to its first damage."""
    scan = _Scan(stream, size)
    stream.seek(0)
    offset = 8  # after the magic
    after_data = False
    try:
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk):
                damage = scan.chunk(record, offset)
                if damage is not None:
                    scan.result.damage = damage
                    return scan.result
            else:
                scan.take(record)
            after_data = after_data or isinstance(record, DataEnd)
            if isinstance(record, Footer):
                return scan.result
            offset = stream.tell()
    except Exception:  # damaged bytes make the reader raise anything
        scan.result.damage = _describe_at(stream, offset, size, after_data)
        if not after_data:
            _salvage_cut_chunk(scan, offset)
    return scan.result


def _salvage_cut_chunk(scan: _Scan, offset: int) -> None:
    """The damaged record may be a chunk cut short: keep what lies whole inside it."""
    stream = scan.stream
    stream.seek(offset)
    head = stream.read(_HEADER)
    if len(head) < _HEADER or head[0] != Opcode.CHUNK:
        return
    body = stream.read(scan.size - offset - _HEADER)
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    except Exception:  # the chunk's own header is cut or garbled: nothing to keep
        return
    scan.chunk(chunk, offset)
