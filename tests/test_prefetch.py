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
