"""Whether several logs are the split files of one recording, judged by their time ranges.

A recorder that splits by size or duration leaves files that follow each other within seconds
(or overlap, when topics go to separate files). Logs far apart in time are separate runs; read
as one, they would make a single run that jumps across days.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timezone

from agrilog.errors import ConfigError
from agrilog.logs.backend import LogSource


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="seconds")


def _span(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def check_one_recording(sources: Sequence[LogSource], max_gap_s: float) -> None:
    """Refuse logs whose time ranges leave a gap longer than `max_gap_s` between them."""
    ranged = sorted(
        ((r, s) for s in sources if (r := s.time_range()) is not None), key=lambda x: x[0][0]
    )
    if not ranged:
        return
    (before, a) = ranged[0]
    for after, b in ranged[1:]:
        gap_s = (after[0] - before[1]) / 1e9
        if gap_s > max_gap_s:
            raise ConfigError(
                f"{a.path} ({_iso(before[0])} .. {_iso(before[1])}) and {b.path} "
                f"({_iso(after[0])} .. {_iso(after[1])}) are {_span(gap_s)} apart, not the "
                f"split files of one recording: ingest them with --each, one run per log "
                f"(or raise --max-split-gap, now {max_gap_s:g} s)"
            )
        if after[1] > before[1]:  # the log that ends last is the one the next must follow
            before, a = after, b
