"""Write the broken-input corpus beside this file (deterministic; rerun after format changes).

    python tests/bad_inputs/make_corpus.py

Each file is small and broken in one way; `expected.json` names the command that reads it and
the exact error line it must give ({input} stands for the file's path).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from mcap.reader import SeekingReader

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from agrilog.logs.messages import CLOUD_TYPE, FIX_TYPE, IMU_TYPE  # noqa: E402
from tests.logbuilder import T0, factory, simple_run, write_log, write_mcap  # noqa: E402


def _clouds(change, seconds: float = 1.0):
    f = factory()
    msgs = simple_run(f, seconds)
    for _topic, msgtype, _t, msg in msgs:
        if msgtype == CLOUD_TYPE:
            change(msg)
    return msgs


def _absurd(msg) -> None:
    msg.width = 200_000_000  # 3.2 GB of points announced, a few kB sent
    msg.row_step = msg.point_step * msg.width


def _wrong_type(msg) -> None:
    for field in msg.fields:
        if field.name == "x":
            field.datatype = 2  # UINT8 where a coordinate must be a float


def _fixes(change, seconds: float = 1.0):
    f = factory()
    msgs = simple_run(f, seconds)
    for _topic, msgtype, _t, msg in msgs:
        if msgtype == FIX_TYPE:
            change(msg)
    return msgs


def _nan_position(msg) -> None:
    msg.latitude = msg.longitude = float("nan")


def _no_fix(msg) -> None:
    msg.status.status = -1


def _zero_step(msg) -> None:
    msg.point_step = 0
    msg.row_step = 0


def _zero_quaternions():
    f = factory()
    msgs = simple_run(f, 1.0)
    for k in range(10):
        imu = f.imu(T0 + k * 100_000_000, "imu", 0.0, 0.01)
        imu.orientation.x = imu.orientation.y = imu.orientation.z = imu.orientation.w = 0.0
        msgs.append(("/imu/heading", IMU_TYPE, T0 + k * 100_000_000 + 2_000_000, imu))
    return sorted(msgs, key=lambda m: m[2])


def _unindexed_bag(path: Path) -> None:
    path.unlink(missing_ok=True)
    write_log(path, simple_run(factory("ros1"), 1.0), fmt="ros1")
    data = bytearray(path.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # what a recorder leaves until it closes the bag
    path.write_bytes(bytes(data))


def _rosbag2_without_db(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
    write_log(path, simple_run(factory("rosbag2"), 0.3), fmt="rosbag2")
    for db in path.glob("*.db3"):
        db.unlink()


def _summary_cut(path: Path) -> None:
    whole = write_mcap(
        path.with_name("_whole.mcap"), simple_run(factory(), 0.5), compression="zstd"
    )
    with whole.open("rb") as stream:
        offset = SeekingReader(stream).get_summary().chunk_indexes[0]
    data = whole.read_bytes()
    whole.unlink()
    data_end = offset.chunk_start_offset + offset.chunk_length + offset.message_index_length
    path.write_bytes(data[: data_end + 60])  # past DataEnd, inside the first summary record


def _unknown_compression(path: Path) -> None:
    write_mcap(path, simple_run(factory(), 0.5), compression="lz4")
    data = path.read_bytes()
    named = b"\x03\x00\x00\x00lz4"
    assert data.count(named) == 2  # the chunk and its index in the summary
    path.write_bytes(data.replace(named, b"\x03\x00\x00\x00bz2"))


def main() -> None:
    (HERE / "not_a_log.mcap").write_text("this is a text file, not a recording\n")
    (HERE / "empty.bag").write_bytes(b"")
    whole = write_log(HERE / "_whole.mcap", simple_run(factory(), 1.0))
    (HERE / "truncated.mcap").write_bytes(whole.read_bytes()[:1500])
    whole.unlink()
    write_log(HERE / "no_fix.mcap", [m for m in simple_run(factory(), 1.0) if m[1] == CLOUD_TYPE])
    write_log(HERE / "absurd_cloud_size.mcap", _clouds(_absurd))
    write_log(HERE / "wrong_point_field_type.mcap", _clouds(_wrong_type))
    _unindexed_bag(HERE / "unindexed.bag")
    _rosbag2_without_db(HERE / "rosbag2_without_db")
    (HERE / "not_sqlite.db3").write_text("a text file named like a rosbag2 database\n")
    (HERE / "rosbag2_empty_metadata").mkdir(exist_ok=True)
    (HERE / "rosbag2_empty_metadata" / "metadata.yaml").write_text("")
    write_log(HERE / "fix_nan_position.mcap", _fixes(_nan_position))
    write_log(HERE / "fix_status_no_fix.mcap", _fixes(_no_fix))
    write_log(HERE / "point_step_zero.mcap", _clouds(_zero_step))
    write_log(HERE / "heading_zero_quaternion.mcap", _zero_quaternions())
    write_log(HERE / "flag_topic_wrong_type.mcap", simple_run(factory(), 1.0))
    write_log(HERE / "cloud_topic_missing.mcap", simple_run(factory(), 1.0))
    _summary_cut(HERE / "summary_truncated.mcap")
    _unknown_compression(HERE / "unknown_compression.mcap")
    (HERE / "field_not_json.geojson").write_text('{"type": "FeatureCollection", "features": [')
    (HERE / "field_point.geojson").write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"id": "r1"},
                        "geometry": {"type": "Point", "coordinates": [3.94, 49.06]},
                    }
                ],
            }
        )
    )
    (HERE / "field_without_id.geojson").write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {
                            "type": "LineString",
                            "coordinates": [[3.94, 49.06], [3.9401, 49.0604]],
                        },
                    }
                ],
            }
        )
    )
    (HERE / "field_bad_columns.csv").write_text("name,lat,lon\nr1,49.06,3.94\n")


if __name__ == "__main__":
    main()
