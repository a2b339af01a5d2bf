"""The read-ahead thread hands over the same messages, in the same order, and then the error."""

import shutil

import pytest

from agrilog.errors import LogReadError
from agrilog.logs.sources import open_logs


def _key(message):
    return message.topic, message.log_time_ns, bytes(message.data)


def test_prefetched_equals_messages(sim_mcap):
    with open_logs([sim_mcap.log]) as logs:
        topics = list(logs.topics())
        direct = [_key(m) for m in logs.messages(topics)]
        for batch in (1, 7, 32):
            ahead = [_key(m) for m in logs.prefetched(topics, depth=16, batch=batch)]
            assert ahead == direct


def test_prefetched_delivers_what_precedes_damage_then_the_error(sim_mcap, tmp_path):
    log = tmp_path / "damaged.mcap"
    shutil.copy(sim_mcap.log, log)
    raw = bytearray(log.read_bytes())
    middle = len(raw) // 2
    raw[middle : middle + 4096] = bytes(4096)  # zeros inside a chunk; the summary stays intact
    log.write_bytes(bytes(raw))
    with open_logs([log]) as logs:
        topics = list(logs.topics())
        direct, ahead = [], []
        with pytest.raises(LogReadError) as first:
            for m in logs.messages(topics):
                direct.append(_key(m))
        with pytest.raises(LogReadError) as second:
            for m in logs.prefetched(topics, batch=32):
                ahead.append(_key(m))
    assert direct and ahead == direct
    assert str(second.value) == str(first.value)


def _library_order(path, topics):
    from mcap.reader import make_reader

    with path.open("rb") as stream:
        return [
            (channel.topic, message.log_time, bytes(message.data))
            for _s, channel, message in make_reader(stream).iter_messages(
                topics=topics, log_time_order=True
            )
        ]


def test_chunks_read_ahead_come_in_the_mcap_readers_order(sim_mcap):
    from agrilog.logs.mcap_source import McapSource

    source = McapSource(sim_mcap.log)
    try:
        topics = sorted(source.topics())
        read = list(source.messages(topics))
        assert all(isinstance(d, memoryview) for _t, _lt, d in read)  # views, not copies
        ours = [(t, lt, bytes(d)) for t, lt, d in read]
        assert len(source._summary.chunk_indexes) > 2  # several chunks read ahead
    finally:
        source.close()
    assert ours == _library_order(sim_mcap.log, topics)


@pytest.mark.parametrize(
    ("compression", "chunk_size", "overlap"),
    [("zstd", 64, False), ("lz4", 64, False), ("none", 64, False), ("zstd", 256, True)],
)
def test_unordered_messages_keep_log_time_order(tmp_path, compression, chunk_size, overlap):
    """One message a chunk: read ahead, ties between chunks included; several: chunks overlap
    in time and the mcap reader's own merge takes over."""
    from mcap.writer import CompressionType, Writer

    from agrilog.logs.mcap_chunks import chunk_plan
    from agrilog.logs.mcap_source import McapSource

    path = tmp_path / f"{compression}.mcap"
    times = [5, 1, 9, 3, 3, 7, 2, 8, 6, 4, 0, 9] * 4  # out of order, ties between chunks
    with path.open("wb") as stream:
        writer = Writer(
            stream, chunk_size=chunk_size, compression=CompressionType[compression.upper()]
        )
        writer.start("ros2", "test")
        schema = writer.register_schema("std_msgs/msg/Bool", "ros2msg", b"bool data")
        a = writer.register_channel("/a", "cdr", schema)
        b = writer.register_channel("/b", "cdr", schema)
        for i, t in enumerate(times):
            payload = bytes([0, 1, 0, 0, i % 2]) + bytes(40)
            writer.add_message(a if i % 3 else b, t * 1000, payload, t * 1000, sequence=i)
        writer.finish()
    source = McapSource(path)
    try:
        assert (chunk_plan(source._summary, {1, 2}) is None) == overlap
        for topics in (["/a", "/b"], ["/b"]):
            ours = [(t, lt, bytes(d)) for t, lt, d in source.messages(topics)]
            assert ours == _library_order(path, topics)
    finally:
        source.close()


@pytest.mark.parametrize("in_order", [True, False])
def test_an_mcap_without_a_summary_is_read_through(tmp_path, in_order):
    # The summary section is optional: without it (no index, no statistics) the file is read
    # in one pass, and sorted in memory where its messages are not in log-time order.
    import pandas as pd
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    from .logbuilder import factory, simple_run, write_mcap

    messages = simple_run(factory(), 5.0)
    if not in_order:  # neighbours swapped, as a recorder with two writer threads may leave them
        messages[0::2], messages[1::2] = messages[1::2], messages[0::2]
    kwargs = {"compression": "zstd", "chunk_size": 20_000}
    frames = []
    for name, summary in (("indexed", True), ("bare", False)):
        (tmp_path / name).mkdir()
        log = write_mcap(tmp_path / name / "run.mcap", messages, summary=summary, **kwargs)
        out = tmp_path / name / "run"
        result = CliRunner().invoke(app, ["ingest", str(log), "--out", str(out), "-q"])
        assert result.exit_code == 0, result.output
        frames.append(pd.read_parquet(out / "frames.parquet"))
    assert len(frames[1]) == 50
    pd.testing.assert_frame_equal(frames[0], frames[1])
