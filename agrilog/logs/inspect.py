"""`agrilog inspect`: what `ros2 bag info` tells, plus what agrilog needs to know.

Format, topics, types, counts, rates, time ranges, how far header stamps sit from log times, and
which topics ingest would read and why (or why none fits).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from agrilog.errors import AgrilogError, ConfigError, LogReadError
from agrilog.logs.messages import NO_ORIENTATION, header_stamp_ns, heading_yaw
from agrilog.logs.sources import LogSet, open_logs
from agrilog.logs.timespan import (
    EPOCH_2000_NS,
    MAX_POSE_GAP_S,
    MAX_SPLIT_GAP_S,
    check_one_recording,
    recorder_clock_off,
    slow_fixes_hint,
)
from agrilog.logs.topics import TopicChoice, headings_unset, rtk_shares, select_topics

log = logging.getLogger(__name__)
SAMPLE = 50
DAY_S = 86400.0


@dataclass(frozen=True)
class TopicReport:
    """One topic as inspect reports it."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float | None
    stamp_offset_s: float | None  # median of log time - header stamp, where messages have a header
    decodable: bool
    problem: str


@dataclass(frozen=True)
class LogReport:
    """One log file or directory."""

    path: str
    format: str
    size_bytes: int
    start_ns: int | None
    end_ns: int | None
    salvaged: str


@dataclass(frozen=True)
class InspectReport:
    """Everything `agrilog inspect` shows, also as JSON."""

    logs: list[LogReport]
    topics: list[TopicReport]
    selection: list[TopicChoice]
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _stamp_offset_words(offset_s: float, hint: str) -> str:
    """What log time minus header stamp means, in words a field engineer acts on."""
    if offset_s > 0:
        return (
            f"messages were logged {offset_s:.3f} s after their header stamps (transport "
            f"latency, or the sensor's clock behind the recorder's{hint})"
        )
    return (
        f"header stamps lie {-offset_s:.3f} s after the moment the message was logged "
        f"(the sensor's clock ahead of the recorder's{hint})"
    )


@dataclass(frozen=True)
class _Sample:
    """What the first messages of a topic tell."""

    rate_hz: float | None  # messages per second over the sample, as `rostopic hz` counts
    interval_s: float | None  # the median interval: a gap or a burst does not move it
    stamp_offset_s: float | None
    undecodable: str


_NO_SAMPLE = _Sample(None, None, None, "")


def _sample_topic(logs: LogSet, topic: str) -> _Sample:
    """Rate and header offset from the first messages of a topic, and why none decodes.

    Both are the header stamps' where the messages have them (what ingest reads by default,
    and what its hints are computed from), else the log times'.
    """
    times, offsets, stamps = [], [], []
    decoded, failed = 0, ""
    for raw in islice(logs.messages([topic]), SAMPLE):
        times.append(raw.log_time_ns)
        try:
            msg = logs.deserialize(raw)
        except AgrilogError as err:
            failed = failed or str(err)
            continue
        decoded += 1
        if getattr(msg, "header", None) is not None:
            stamp = header_stamp_ns(msg)
            offsets.append((raw.log_time_ns - stamp) / 1e9)
            stamps.append(stamp)
    ticks = np.sort(np.asarray(stamps if len(set(stamps)) >= 2 else times, dtype=np.int64))
    span = int(ticks[-1] - ticks[0]) if len(ticks) >= 2 else 0
    rate = 1e9 * (len(ticks) - 1) / span if span > 0 else None
    gaps = np.diff(np.unique(ticks))
    interval = float(np.median(gaps)) / 1e9 if len(gaps) else None
    undecodable = (
        "" if decoded or not times else f"none of its first {len(times)} decodes: {failed}"
    )
    offset = float(np.median(offsets)) if offsets else None
    return _Sample(rate, interval, offset, undecodable)


def _cloud_layout_problem(logs: LogSet, topic: str | None) -> str | None:
    """Why ingest would refuse the first cloud of `topic` (its fields, sizes), or None."""
    if topic is None:
        return None
    from agrilog.logs.pointcloud import cloud_fields  # numba: only where there is a cloud

    for raw in islice(logs.messages([topic]), 1):
        try:
            cloud_fields(logs.deserialize(raw))
        except AgrilogError as err:
            return f"{topic}: ingest cannot read its first cloud: {err}"
    return None


def _heading_problem(logs: LogSet, topic: str | None) -> str | None:
    """Why ingest would refuse the heading topic: none of its first messages holds an orientation."""
    if topic is None:
        return None
    read = 0
    for raw in islice(logs.messages([topic]), SAMPLE):
        try:
            msg = logs.deserialize(raw)
        except AgrilogError:
            continue
        read += 1
        if np.isfinite(heading_yaw(msg)):
            return None
    if not read:
        return None  # none decodes: said with the topic's sample
    return (
        f"{topic}: none of its first {read} messages holds an orientation ({NO_ORIENTATION}): "
        "ingest would refuse it; --heading-from-track uses the GNSS course instead"
    )


def _first_fixes(source: Any, topic: str) -> dict[int, tuple[float, float]]:
    """Latitude and longitude of a log's first fixes by header stamp (what ingest aligns by)."""
    fixes = {}
    for _, _, raw in islice(source.messages([topic]), SAMPLE):
        try:
            msg = source.deserialize(topic, raw)
            fixes[header_stamp_ns(msg)] = (float(msg.latitude), float(msg.longitude))
        except (AgrilogError, AttributeError, TypeError, ValueError):
            continue
    return fixes


def _two_recordings(logs: LogSet, fix_topic: str | None) -> str | None:
    """Words for two logs whose first fixes share their seconds but not their positions.

    Split files that overlap repeat the same fixes; two recordings of one time (two robots,
    a day's logs named together) hold different ones, which ingest refuses to merge. Only the
    first fixes of each log are read, as for the rest of inspect's sample.
    """
    if fix_topic is None or len(logs.sources) < 2:
        return None
    firsts = [
        (source.path, fixes)
        for source in logs.sources
        if fix_topic in source.topics() and (fixes := _first_fixes(source, fix_topic))
    ]
    for path, mine in firsts:
        low, high = min(mine), max(mine)
        for other, theirs in firsts:
            if other == path:
                continue
            for stamp, place in sorted(theirs.items()):
                known = mine.get(stamp)
                if low <= stamp <= high and not (
                    known is not None and np.array_equal(known, place, equal_nan=True)
                ):
                    return (
                        f"{path} and {other} both hold {fix_topic} fixes around "
                        f"{stamp / 1e9:.3f} s, and not the same ones: two recordings, not the "
                        "split files of one"
                    )
    return None


def _one_recording_warnings(logs: LogSet, fix_topic: str | None) -> list[str]:
    """What ingest would say of the logs as one run: the holes it warns of, or its refusal."""
    try:
        holes = check_one_recording(logs.sources, MAX_SPLIT_GAP_S)
    except ConfigError as err:
        return [f"ingest would refuse them as one run: {err}"]
    except LogReadError as err:
        return [f"ingest would refuse {err.path}: {err.reason}"]
    clash = _two_recordings(logs, fix_topic)
    if clash:
        return [
            f"ingest would refuse them as one run: {clash}; ingest them with --each, one run "
            "per log"
        ]
    return holes


def inspect_logs(
    paths: list[Path], *, salvage: bool = False, named: dict[str, str | None] | None = None
) -> InspectReport:
    """Describe the logs of one run and the topics ingest would read."""
    with open_logs(paths, salvage=salvage) as logs:
        infos = logs.topics()
        logs_out = []
        for source in logs.sources:
            span = source.time_range()
            logs_out.append(
                LogReport(
                    path=str(source.path),
                    format=source.format,
                    size_bytes=_size(source.path),
                    start_ns=span[0] if span else None,
                    end_ns=span[1] if span else None,
                    salvaged=source.salvaged,
                )
            )
        topics, samples = [], {}
        for name in sorted(infos):
            info = infos[name]
            sample = _sample_topic(logs, name) if info.decodable and info.count else _NO_SAMPLE
            samples[name] = sample
            topics.append(
                TopicReport(
                    name,
                    info.msgtype,
                    info.count,
                    sample.rate_hz,
                    sample.stamp_offset_s,
                    info.decodable and not sample.undecodable,
                    info.problem or sample.undecodable,
                )
            )
        rtk = {} if (named or {}).get("fix") else rtk_shares(logs, infos)
        unset = {} if (named or {}).get("heading") else headings_unset(logs, infos)
        selection = select_topics(infos, named, rtk, unset)
        for source in logs.sources:
            log.info("%s: %s, %d topics", source.path, source.format, len(source.topics()))
        for choice in selection.choices():
            log.info("%s topic: %s (%s)", choice.role, choice.topic or "none", choice.reason)
        warnings = []
        clock = recorder_clock_off(logs.sources)
        read = {choice.topic for choice in selection.choices() if choice.topic}
        spans = [span for source in logs.sources if (span := source.time_range())]
        log_start = min((span[0] for span in spans), default=0)
        for t in topics:
            offset = t.stamp_offset_s if t.topic in read else None  # what ingest reads alone
            if offset is not None and abs(offset) > 1e8:
                years = abs(offset) / (365.25 * 86400)
                stamped = log_start - int(offset * 1e9)  # where the stamps lie
                where = (
                    "stamps near 1970 (a sensor clock never set)"
                    if stamped < EPOCH_2000_NS
                    else f"stamps in {datetime.fromtimestamp(stamped / 1e9, timezone.utc).year} "
                    "(a sensor clock set wrong)"
                )
                warnings.append(
                    f"{t.topic}: header stamps {years:.0f} years from the log times; "
                    + (
                        f"{clock}: ingest reads the header stamps (its default)"
                        if clock
                        else f"{where}: ingest with --time-source log"
                    )
                )
            elif offset is not None and abs(offset) > DAY_S:
                warnings.append(
                    f"{t.topic}: header stamps {abs(offset) / DAY_S:.0f} days from the log times"
                    " (a clock set wrong, not latency); "
                    + (
                        f"{clock}: ingest reads the header stamps (its default)"
                        if clock
                        else "ingest with --time-source log to align by the recorder's clock"
                    )
                )
            elif offset is not None and abs(offset) > 0.2:
                hint = ""
                for known, what in ((18.0, "GPS-UTC"), (37.0, "TAI-UTC")):
                    if abs(abs(offset) - known) < 0.5:
                        hint = f"; about {what}, {known:.0f} s"
                warnings.append(f"{t.topic}: {_stamp_offset_words(offset, hint)}")
        for problem in (
            _cloud_layout_problem(logs, selection.cloud.topic),
            _heading_problem(logs, selection.heading.topic),
        ):
            warnings.extend([problem] if problem else [])
        warnings += _one_recording_warnings(logs, selection.fix.topic)
        fix_interval = samples.get(selection.fix.topic or "", _NO_SAMPLE).interval_s
        if fix_interval:
            slow = slow_fixes_hint(selection.fix.topic, fix_interval, MAX_POSE_GAP_S)
            warnings.extend([slow] if slow else [])
        if not infos:
            warnings.append("the log holds no topic")
        return InspectReport(logs_out, topics, selection.choices(), warnings)
