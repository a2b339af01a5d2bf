"""What an ingest produced, as typed values: read from run.json in one place.

The CLI and fleet outcomes use these instead of the manifest's dict, so a key renamed in the
manifest breaks here, once, not in every printer. Plain frozen dataclasses: they pickle, so a
worker process or a Dask worker hands them back as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class CloudCounts:
    """Clouds the log held, those kept, and those dropped per reason (every reason listed)."""

    seen: int
    kept: int
    dropped: dict[str, int]

    @classmethod
    def from_manifest(cls, counts: dict[str, Any]) -> CloudCounts:
        """From run.json's `counts`."""
        return cls(
            seen=int(counts["clouds_seen"]),
            kept=int(counts["kept"]),
            dropped={str(k): int(n) for k, n in counts["dropped"].items()},
        )

    @property
    def dropped_total(self) -> int:
        """Clouds dropped for any reason."""
        return sum(self.dropped.values())

    def as_dict(self) -> dict[str, Any]:
        """The manifest's form (clouds_seen, kept, dropped)."""
        return {"clouds_seen": self.seen, "kept": self.kept, "dropped": dict(self.dropped)}


@dataclass(frozen=True)
class TopicPick:
    """The topic ingest read for one role (None: none), and why that one."""

    topic: str | None
    reason: str


@dataclass(frozen=True)
class RunSummary:
    """A run as the CLI reports it: where it is, its CRS and heading source, counts, warnings."""

    run_dir: Path
    crs: str
    heading_source: str
    counts: CloudCounts
    topics: dict[str, TopicPick]
    warnings: tuple[str, ...]

    @classmethod
    def from_manifest(cls, run_dir: Path, manifest: dict[str, Any]) -> RunSummary:
        """From a run directory and its run.json."""
        return cls(
            run_dir=Path(run_dir),
            crs=str(manifest["crs"]["name"]),
            heading_source=str(manifest["heading"]["source"]),
            counts=CloudCounts.from_manifest(manifest["counts"]),
            topics={
                role: TopicPick(topic=c["topic"], reason=c["reason"])
                for role, c in manifest["topics"].items()
            },
            warnings=tuple(manifest["warnings"]),
        )
