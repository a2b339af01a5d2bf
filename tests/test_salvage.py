"""`--salvage` keeps every complete message before the damage of an MCAP, inside chunks too."""

from __future__ import annotations

import json

import pytest
from mcap.reader import SeekingReader
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.logs.messages import CLOUD_TYPE
from agrilog.logs.sources import open_source

from .logbuilder import factory, simple_run, write_mcap

runner = CliRunner()


def _cut_inside_the_chunk(tmp_path, compression: str, keep: float = 0.7):
    """A 10 s log (100 clouds) in a single chunk, cut at `keep` of the chunk's bytes."""
    whole = write_mcap(
        tmp_path / f"whole_{compression}.mcap",
        # A few nanoseconds added to each stamp give every cloud its own random points, so the
        # chunk does not compress to a single block.
        simple_run(factory(), 10.0, cloud_stamp=lambda t: t + (t // 10**8) % 997),
        compression=compression,
        chunk_size=64 << 20,
    )
    with whole.open("rb") as stream:
        (chunk,) = SeekingReader(stream).get_summary().chunk_indexes
    data = whole.read_bytes()
    cut = chunk.chunk_start_offset + int(chunk.chunk_length * keep)
    broken = tmp_path / f"cut_{compression}.mcap"
    broken.write_bytes(data[:cut])
    return broken


def _clouds_read(path) -> int:
    source = open_source(path, salvage=True)
    try:
        topics = source.topics()
        return sum(t.count for t in topics.values() if t.msgtype == CLOUD_TYPE)
    finally:
        source.close()


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_salvage_keeps_what_precedes_damage_inside_a_chunk(tmp_path, compression):
    broken = _cut_inside_the_chunk(tmp_path, compression)
    clouds = _clouds_read(broken)
    # The cut at 70% of the chunk's bytes leaves well over half of the clouds whole; compressed,
    # whatever the frames decompress to before the cut (lz4 blocks of 64 KiB, zstd blocks).
    low = 50 if compression == "none" else 1
    assert low <= clouds < 100


def test_salvaged_ingest_says_how_many_clouds_it_saved(tmp_path):
    broken = _cut_inside_the_chunk(tmp_path, "none")
    out = tmp_path / "run"
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(out), "--salvage", "-q"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "run.json").read_text())
    clouds = manifest["counts"]["clouds_seen"]
    assert clouds >= 50
    line = f"salvaged {clouds} complete clouds"
    assert line in result.output
    assert any(line in w for w in manifest["warnings"])
    assert manifest["sources"][0]["salvaged"].startswith(line)


def test_salvage_that_saves_no_cloud_says_so(tmp_path):
    broken = _cut_inside_the_chunk(tmp_path, "none", keep=0.005)
    size = broken.stat().st_size
    out = tmp_path / "run"
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(out), "--salvage", "-q"])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert "salvaged no complete cloud up to the damage: " in lines[0]
    assert "no topic of type" not in lines[0]
    assert str(broken) in lines[0]
    assert size > 0
    assert not out.exists()


def test_a_damaged_length_field_is_named_with_its_byte_and_the_way_out(tmp_path):
    whole = write_mcap(tmp_path / "whole.mcap", simple_run(factory(), 1.0), compression="zstd")
    with whole.open("rb") as stream:
        (chunk,) = SeekingReader(stream).get_summary().chunk_indexes
    at = chunk.chunk_start_offset
    # The chunk's record length garbled, and the summary (whose index would route around it) lost.
    data = bytearray(whole.read_bytes()[: at + chunk.chunk_length])
    data[at + 1 : at + 9] = (2**62).to_bytes(8, "little")
    broken = tmp_path / "bad_length.mcap"
    broken.write_bytes(bytes(data))
    out = tmp_path / "run"
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(out), "-q"])
    assert result.exit_code == 1, result.output
    (line,) = [line for line in result.output.splitlines() if line.strip()]
    assert line == (
        f"error: {broken}: MCAP is damaged: the record at byte {at} is damaged (its length field "
        "points past the end of the file); pass --salvage to keep the complete messages before it"
    )
    assert not out.exists()
    # The chunk's own header still says how long its data is: salvage reads all ten clouds.
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(out), "-q", "--salvage"])
    assert result.exit_code == 0, result.output
    assert json.loads((out / "run.json").read_text())["counts"]["kept"] == 10


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_a_flipped_byte_inside_a_chunk_is_caught_by_its_crc(tmp_path, compression):
    # 30 s in chunks of ~1 s; a byte flipped in a middle chunk's points still decompresses.
    msgs = simple_run(factory(), 30.0, cloud_stamp=lambda t: t + (t // 10**8) % 997)
    whole = write_mcap(tmp_path / "whole.mcap", msgs, compression=compression, chunk_size=20_000)
    with whole.open("rb") as stream:
        chunks = SeekingReader(stream).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    data = bytearray(whole.read_bytes())
    at = middle.chunk_start_offset + middle.chunk_length - 200  # inside its records, near the end
    data[at] ^= 0x01
    broken = tmp_path / "flipped.mcap"
    broken.write_bytes(bytes(data))
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(tmp_path / "r"), "-q"])
    assert result.exit_code == 1 and not (tmp_path / "r").exists()
    said = f"the chunk at byte {middle.chunk_start_offset}"
    assert said in result.output and "--salvage" in result.output, result.output
    out = tmp_path / "salvaged"
    result = runner.invoke(app, ["ingest", str(broken), "--out", str(out), "--salvage", "-q"])
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "run.json").read_text())
    note = manifest["sources"][0]["salvaged"]
    assert note.startswith("skipped 1 damaged chunk") and said in note, note
    assert any(note in w for w in manifest["warnings"])
    assert 200 < manifest["counts"]["clouds_seen"] < 300  # the other chunks' clouds, every one
    # The skipped clouds are counted, from the chunk's message index: none is lost unsaid.
    with whole.open("rb") as stream:
        reader = SeekingReader(stream)
        every = sum(1 for _ in reader.iter_messages(topics=["/points"]))
    lost = every - manifest["counts"]["clouds_seen"]
    assert lost > 0 and f"{lost} on /points" in note, note


def test_a_rosbag2_folder_of_mcap_cut_short_is_named_and_salvaged(tmp_path):
    # `ros2 bag record` killed: its folder's MCAP file ends mid-chunk, and rosbags cannot open
    # it. The folder reads as its MCAP file: the damage named, --salvage keeping what is whole.
    from agrilog.logs.writer import open_log_writer

    f = factory("rosbag2")
    writer = open_log_writer(tmp_path / "bag", "rosbag2", f, storage="mcap")
    msgs = simple_run(f, 10.0, cloud_stamp=lambda t: t + (t // 10**8) % 997)
    for topic, msgtype in dict.fromkeys((m[0], m[1]) for m in msgs):
        writer.add_topic(topic, msgtype)
    for topic, msgtype, log_time, msg in msgs:
        writer.write(topic, log_time, f.serialize(msg, msgtype))
    writer.close()
    (part,) = (tmp_path / "bag").glob("*.mcap")
    part.write_bytes(part.read_bytes()[: part.stat().st_size * 2 // 3])
    bag, out = tmp_path / "bag", tmp_path / "run"
    refused = runner.invoke(app, ["ingest", str(bag), "--out", str(out), "-q"])
    assert refused.exit_code == 1 and not out.exists()
    assert f"{part}: MCAP is damaged: the file is cut short" in refused.output, refused.output
    assert "pass --salvage" in refused.output
    saved = runner.invoke(app, ["ingest", str(bag), "--out", str(out), "--salvage", "-q"])
    assert saved.exit_code == 0, saved.output
    clouds = json.loads((out / "run.json").read_text())["counts"]["clouds_seen"]
    assert 30 <= clouds < 100
