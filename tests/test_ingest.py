import json

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from agrilog.manifest import load_schema, validate
from agrilog.runs.ingest import IngestConfig, ingest
from agrilog.runs.run import load_run


def _compare(result, truth_path):
    frames = result.frames
    truth = pd.read_parquet(truth_path)
    merged = frames.merge(truth, on="stamp_ns", suffixes=("", "_true"))
    assert len(merged) == len(truth) == len(frames)  # every cloud accounted for, stamps preserved
    kept = merged[merged["status"] == "kept"]
    pos = np.hypot(kept["x"] - kept["x_true"], kept["y"] - kept["y_true"])
    sensor = np.hypot(
        kept["sensor_x"] - kept["sensor_x_true"], kept["sensor_y"] - kept["sensor_y_true"]
    )
    yaw = np.degrees(np.abs(np.angle(np.exp(1j * (kept["yaw"] - kept["yaw_true"])))))
    return merged, kept, pos, sensor, yaw


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "rosbag2", "mcap-ros1"])
def test_round_trip_each_format(sim_factory, tmp_path, fmt):
    # The other formats carry the same messages: the first row and its U-turn are enough.
    sim = sim_factory(format=fmt, max_duration_s=40.0) if fmt != "mcap" else sim_factory()
    result = ingest([sim.log], tmp_path / "run")
    merged, kept, pos, sensor, yaw = _compare(result, sim.truth)
    assert result.counts["kept"] == len(merged)  # clean RTK: nothing to drop
    assert np.percentile(pos, 99) < 0.03 and np.percentile(sensor, 99) < 0.03
    assert yaw.max() < 0.5
    assert (kept["z"] - kept["z_true"]).abs().median() < 0.05
    flag = kept["in_row_flag"].astype(bool) == kept["in_row"]
    assert flag.mean() > 0.99
    assert result.manifest["mounts"]["lidar"]["source"] == "tf_static"


def test_rosbag2_mcap_storage(sim_factory, tmp_path):
    sim = sim_factory(format="rosbag2", storage="mcap", max_duration_s=8.0)
    result = ingest([sim.log], tmp_path / "run")
    assert result.counts["kept"] == result.counts["clouds_seen"] > 50


def test_run_directory_contract(sim_mcap, tmp_path):
    result = ingest([sim_mcap.log], tmp_path / "run")
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    validate(manifest, "run", where="run.json")
    assert manifest["sources"][0]["sha256"] == result.manifest["sources"][0]["sha256"]
    assert manifest["crs"]["epsg"] == 32631
    run = load_run(tmp_path / "run")
    clouds = dict(run.iter_clouds())
    assert set(clouds) == set(run.kept["frame"])
    frame = int(run.kept["frame"].iloc[len(run.kept) // 2])
    pts = clouds[frame]
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    assert len(pts) == int(run.frames.loc[frame, "points_roi"])
    assert np.abs(pts[:, :2]).max() <= 30.0
    # Base axes: the ground lies about the LiDAR's height below the sensor origin.
    assert np.median(pts[:, 2]) < -1.0
    assert set(load_schema("run")["required"]) <= set(manifest)


def test_gnss_outages_are_dropped_with_reasons(sim_factory, tmp_path):
    sim = sim_factory(gnss_outages=2)
    result = ingest([sim.log], tmp_path / "run")
    dropped = result.counts["dropped"]
    assert dropped["fix_quality"] > 20
    assert result.counts["kept"] + sum(dropped.values()) == result.counts["clouds_seen"]
    _, _, pos, _, _ = _compare(result, sim.truth)
    assert np.percentile(pos, 99) < 0.03  # float fixes never placed a cloud
    # Accepting float fixes keeps more clouds, and worse ones.
    loose = ingest(
        [sim.log], tmp_path / "loose", IngestConfig(min_fix_status=0, max_fix_sigma_m=1.0)
    )
    assert loose.counts["kept"] > result.counts["kept"]


def test_heading_from_track_and_lever_options(sim_mcap, tmp_path):
    config = IngestConfig(
        heading_from_track=True,
        lidar_mount=(0.9, 0.0, 2.33618, 180.0),
        antenna_lever=(-0.4, 0, 2.5),
    )
    result = ingest([sim_mcap.log], tmp_path / "run", config)
    assert result.manifest["heading"]["source"] == "track"
    assert result.manifest["mounts"]["lidar"]["source"] == "options"
    _, kept, pos, _, yaw = _compare(result, sim_mcap.truth)
    in_rows = kept["segment"] == "row"
    assert np.median(yaw[in_rows]) < 2.0
    assert np.percentile(pos[in_rows], 95) < 0.05
    # The lane ahead needs the robot's own heading: left out, and said, rather than the
    # course's sideslip read as an obstacle in every row.
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    taken = frames.loc[frames["status"] == "kept", ["health_lane_blocked_m", "health_near"]]
    assert taken["health_lane_blocked_m"].isna().all() and taken["health_near"].notna().all()
    assert any("lane ahead" in w and "GNSS course" in w for w in result.manifest["warnings"])
    heading = result.manifest["topics"]["heading"]  # the topic it ignored is not named read
    assert heading["topic"] is None and "--heading-from-track" in heading["reason"]


def _split_mcap(src, first, second):
    """Write the first and second half of an MCAP (by log time) as two files, like a split bag."""
    with open(src, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        middle = (summary.statistics.message_start_time + summary.statistics.message_end_time) // 2
        outs = [open(first, "wb"), open(second, "wb")]
        writers = [Writer(o) for o in outs]
        ids = [{}, {}]
        for w in writers:
            w.start(profile="ros2", library="test split")
        for schema, channel, message in reader.iter_messages():
            k = 0 if message.log_time < middle or channel.topic == "/tf_static" else 1
            w = writers[k]
            if channel.id not in ids[k]:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[k][channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, sid
                )
            w.add_message(ids[k][channel.id], message.log_time, message.data, message.publish_time)
        for w, o in zip(writers, outs, strict=True):
            w.finish()
            o.close()


def test_split_logs_of_one_run_merge(sim_mcap, tmp_path):
    first, second = tmp_path / "part_0.mcap", tmp_path / "part_1.mcap"
    _split_mcap(sim_mcap.log, first, second)
    whole = ingest([sim_mcap.log], tmp_path / "whole")
    split = ingest([second, first], tmp_path / "split")  # order of arguments does not matter
    assert set(split.frames["source"]) == {"part_0.mcap", "part_1.mcap"}
    assert np.all(np.diff(split.frames["log_time_ns"]) >= 0)
    cols = ["stamp_ns", "status", "x", "y", "yaw", "points_roi"]
    pd.testing.assert_frame_equal(split.frames[cols], whole.frames[cols])


def test_in_row_flags_are_looked_up_near_the_batch_alone():
    # The flags near a batch give what all of them give, in log order or out of it.
    from agrilog.runs.align import _FlagLookup

    rng = np.random.default_rng(3)
    times = np.cumsum(rng.integers(50, 150, 400)) * 1_000_000  # a flag every 0.05-0.15 s
    values = rng.random(400) < 0.5
    in_order, shuffled = _FlagLookup(100e6), _FlagLookup(100e6)
    for t, v in zip(times, values, strict=True):
        in_order.add(int(t), bool(v))
    for i in rng.permutation(400):
        shuffled.add(int(times[i]), bool(values[i]))
    assert in_order.in_order and not shuffled.in_order
    stamps = np.sort(rng.integers(times[0] - 10**9, times[-1] + 10**9, 64))
    nearest = np.abs(stamps[:, None] - times[None, :]).argmin(axis=1)
    close = np.abs(stamps - times[nearest]) <= 100e6
    for lookup in (in_order, shuffled):
        got = lookup.at(stamps)
        assert got.isna().tolist() == (~close).tolist()
        assert got[close].astype(bool).tolist() == values[nearest][close].tolist()


def _turn_headings(src, dst, degrees: float) -> None:
    """Copy an MCAP with the yaw of every Imu orientation turned by `degrees`."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    half = np.radians(degrees) / 2
    turn = np.array([0.0, 0.0, np.sin(half), np.cos(half)])  # x, y, z, w about z
    with open(src, "rb") as stream, open(dst, "wb") as out:
        reader, writer = make_reader(stream), Writer(out)
        writer.start(profile="ros2", library="test turn")
        ids = {}
        for schema, channel, message in reader.iter_messages():
            if channel.id not in ids:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid
                )
            data = message.data
            if schema.name == "sensor_msgs/msg/Imu":
                msg = store.deserialize_cdr(data, schema.name)
                q = msg.orientation
                x, y, z, w = q.x, q.y, q.z, q.w
                tx, ty, tz, tw = turn  # turn * q: the orientation yawed in the world
                q.x = tw * x + tx * w + ty * z - tz * y
                q.y = tw * y - tx * z + ty * w + tz * x
                q.z = tw * z + tx * y - ty * x + tz * w
                q.w = tw * w - tx * x - ty * y - tz * z
                data = store.serialize_cdr(msg, schema.name)
            writer.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        writer.finish()


def test_a_heading_that_is_not_the_way_the_robot_drove_is_named(sim_mcap, tmp_path):
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    turned = tmp_path / "turned.mcap"
    _turn_headings(sim_mcap.log, turned, 90.0)
    done = CliRunner().invoke(app, ["ingest", str(turned), "--out", str(tmp_path / "run")])
    assert done.exit_code == 0, done.output
    warned = json.loads((tmp_path / "run" / "run.json").read_text())["warnings"]
    said = [w for w in warned if "course over ground" in w]
    assert len(said) == 1 and "/gnss/heading" in said[0] and "--heading-from-track" in said[0]
    assert "median 90 degrees" in said[0]
    assert "course over ground" in " ".join(done.output.split())
    # The log as recorded, and the GNSS course itself, are the way the robot drove.
    for config in (IngestConfig(), IngestConfig(heading_from_track=True)):
        result = ingest([sim_mcap.log], tmp_path / "plain", config, force=True)
        assert not [w for w in result.manifest["warnings"] if "course over ground" in w]
