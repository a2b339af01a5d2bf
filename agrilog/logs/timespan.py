"""Time in the logs: are several the split files of one recording; are fixes often enough.

A recorder that splits by size or duration leaves files that follow each other within seconds
(or overlap, when topics go to separate files). Logs far apart in time are separate runs; read
as one, they would make a single run that jumps across days.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from datetime import datetime, timezone

from agrilog.errors import ConfigError, LogReadError
from agrilog.logs.backend import LogSource


def _iso(ns: int) -> str:
    try:
        return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="seconds")
    except (OverflowError, ValueError, OSError):  # past year 9999, or before year 1
        return f"{ns} ns"


def _span(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


MAX_SPLIT_GAP_S = 300.0  # the default: split files of one recording at most this far apart
SPLIT_HOLE_S = 5.0  # a hole between split files that long is said: a file may be missing
EPOCH_2000_NS = 946_684_800 * 10**9  # no robot log of this field was stamped before it
LAST_NS = 2**63 - 1  # 2262-04-11: the last moment a signed 64-bit count of nanoseconds holds
AHEAD_NS = 86_400 * 10**9  # log times more than a day ahead of this machine's clock


def recorder_clock_off(sources: Sequence[LogSource]) -> str | None:
    """Words for log times no recorder writes today (before 2000, or ahead of now); else None.

    A robot's computer that booted without a time source records with its own idea of now; the
    sensors' header stamps, from the GNSS or PTP clock, are then the right ones.
    """
    now = time.time_ns()
    for source in sources:
        span = source.time_range()
        if span is not None and not EPOCH_2000_NS <= span[0] <= now + AHEAD_NS:
            return f"{source.path}'s log times begin {_iso(span[0])}, a recorder clock set wrong"
    return None


def check_one_recording(sources: Sequence[LogSource], max_gap_s: float) -> list[str]:
    """Refuse logs whose time ranges leave a gap longer than `max_gap_s` between them.

    Returns a warning for each shorter hole over SPLIT_HOLE_S: one split file left out, say.
    """
    ranged = sorted(
        ((r, s) for s in sources if (r := s.time_range()) is not None), key=lambda x: x[0][0]
    )
    holes: list[str] = []
    if not ranged:
        return holes
    for (_, end), source in ranged:
        if end > LAST_NS:
            raise LogReadError(
                source.path,
                f"log times reach {end} ns, past 2262-04-11, the last moment a timestamp holds "
                "(a recorder clock set wrong)",
            )
    (before, a) = ranged[0]
    for after, b in ranged[1:]:
        gap_s = (after[0] - before[1]) / 1e9
        if SPLIT_HOLE_S < gap_s <= max_gap_s:
            holes.append(
                f"{a.path} ends {_span(gap_s)} before {b.path} begins: nothing was recorded in "
                "between (is a split file missing?)"
            )
        if gap_s > max_gap_s:
            raise ConfigError(
                f"{a.path} ({_iso(before[0])} .. {_iso(before[1])}) and {b.path} "
                f"({_iso(after[0])} .. {_iso(after[1])}) are {_span(gap_s)} apart, not the "
                f"split files of one recording: ingest them with --each, one run per log "
                f"(or raise --max-split-gap, now {max_gap_s:g} s)"
            )
        if after[1] > before[1]:  # the log that ends last is the one the next must follow
            before, a = after, b
    return holes


MAX_POSE_GAP_S = 0.25  # the default: a cloud's nearest fix within it, its two within twice it


def slow_fixes_hint(
    topic: str, interval_s: float, max_pose_gap_s: float, what: str = "fixes"
) -> str | None:
    """Why fixes this far apart place no cloud under `max_pose_gap_s`, and the gap that would.

    A cloud is placed between the fixes around it when the nearer lies within the gap and the
    two within twice it (a longer span is a GNSS outage): fixes slower than that never are.
    """
    if interval_s <= 2 * max_pose_gap_s:
        return None
    # Their span within 1.2 x the interval, in steps of 0.05 s; the 5 ms given back keep a
    # sampled interval a hair over 1 s (inspect's) on the same step as the log's own median.
    enough = math.ceil((0.6 * interval_s - 0.005) / 0.05) * 0.05
    return (
        f"{topic}: {what} come every {interval_s:.2f} s, more than twice --max-pose-gap "
        f"{max_pose_gap_s:g} s: a cloud between two of them is not placed; pass --max-pose-gap "
        f"{enough:.2f}"
    )
