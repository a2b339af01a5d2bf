"""Tiny hand-made logs for bad-input tests, written with the official writers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrilog.logs.messages import CLOUD_TYPE, FIX_TYPE, MessageFactory, point_dtype
from agrilog.logs.writer import open_log_writer, ros_version_of

T0 = 1_781_510_400 * 10**9


def write_log(path: Path, messages, fmt: str = "mcap") -> Path:
    """messages: (topic, msgtype, log_time_ns, message built with `factory(fmt)`)."""
    factory = MessageFactory.for_ros(ros_version_of(fmt))
    writer = open_log_writer(path, fmt, factory)
    seen = set()
    for topic, msgtype, _, _ in messages:
        if topic not in seen:
            writer.add_topic(topic, msgtype)
            seen.add(topic)
    for topic, msgtype, log_time, msg in messages:
        writer.write(topic, log_time, factory.serialize(msg, msgtype))
    writer.close()
    return path


def factory(fmt: str = "mcap") -> MessageFactory:
    return MessageFactory.for_ros(ros_version_of(fmt))


def cloud(f: MessageFactory, stamp_ns: int, n: int = 200):
    pts = np.zeros(n, point_dtype("compact"))
    rng = np.random.default_rng(stamp_ns % 1000)
    pts["x"] = rng.uniform(1, 10, n)
    pts["y"] = rng.uniform(-3, 3, n)
    pts["z"] = rng.uniform(-1, 1, n)
    return f.cloud(stamp_ns, "lidar", pts, 1, n)


def fix(f: MessageFactory, stamp_ns: int, status: int = 2, lat: float = 49.06, lon: float = 3.94):
    lon = lon + (stamp_ns - T0) * 1e-14  # drifting east
    return f.fix(stamp_ns, "gps", lat, lon, 150.0, status=status, sigma_h=0.01, sigma_v=0.02)


def simple_run(
    f: MessageFactory,
    seconds: float = 3.0,
    *,
    fix_status: int = 2,
    t0: int = T0,
    cloud_stamp=lambda t: t,
):
    """10 Hz clouds and fixes; `cloud_stamp` maps a nominal stamp to the one written."""
    out = []
    for k in range(int(seconds * 10)):
        t = t0 + k * 100_000_000
        out.append(("/gps/fix", FIX_TYPE, t + 1_000_000, fix(f, t, fix_status)))
        out.append(("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, cloud_stamp(t))))
    return out


def write_mcap(
    path: Path,
    messages,
    *,
    compression: str = "none",
    chunk_size: int = 1 << 20,
    summary: bool = True,
):
    """Like `write_log` for ROS 2 MCAP, with the chunk compression chosen ('none', 'lz4', 'zstd').

    `summary` False writes no summary section at all (no index, no statistics): it is optional.
    """
    from mcap.writer import CompressionType, IndexType, Writer

    f = factory("mcap")
    bare = {} if summary else {
        "index_types": IndexType.NONE,
        "repeat_channels": False,
        "repeat_schemas": False,
        "use_statistics": False,
        "use_summary_offsets": False,
    }  # fmt: skip
    with path.open("wb") as stream:
        writer = Writer(
            stream, chunk_size=chunk_size, compression=CompressionType[compression.upper()], **bare
        )
        writer.start(profile="ros2", library="agrilog tests")
        schemas: dict[str, int] = {}
        channels: dict[tuple[str, str], int] = {}  # a channel per topic and type, as MCAP allows
        for topic, msgtype, log_time, msg in messages:
            if msgtype not in schemas:
                schemas[msgtype] = writer.register_schema(
                    msgtype, "ros2msg", f.msgdef(msgtype).encode()
                )
            if (topic, msgtype) not in channels:
                channels[topic, msgtype] = writer.register_channel(topic, "cdr", schemas[msgtype])
            data = bytes(f.serialize(msg, msgtype))
            writer.add_message(channels[topic, msgtype], log_time, data, log_time)
        writer.finish()
    return path
