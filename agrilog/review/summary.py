"""What `review` and `season` found, as typed values: read from their report in one place."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class RowReview:
    """One row of the field over every pass of every reviewed run."""

    row: str
    role: str | None
    passes: int
    metres_driven: float
    confident_share: float | None  # of the in-row core time with delta >= 0.5; None: not driven
    events: int
    event_s: float
    confident_share_by_model: tuple[float | None, ...] = ()  # the same, by each model reviewed


@dataclass(frozen=True)
class ReviewSummary:
    """A review as the CLI reports it: the runs, the rows, the events, what was skipped."""

    out_dir: Path
    runs: tuple[str, ...]
    events: int
    rows: tuple[RowReview, ...]
    warnings: tuple[str, ...]
    notes: tuple[str, ...]  # outputs skipped, e.g. for a missing optional dependency
    models: tuple[str, ...] = ()
    disagreements: int | None = None  # with two models: core episodes where they disagree
    agreement_share: float | None = None  # of the in-row core time where they agree

    @classmethod
    def from_report(
        cls, out_dir: Path, report: dict[str, Any], notes: tuple[str, ...] = ()
    ) -> ReviewSummary:
        """From a review directory, its report.json, and the notes `review_runs` made."""
        return cls(
            out_dir=Path(out_dir),
            runs=tuple(r["name"] for r in report["runs"]),
            events=len(report["events"]),
            rows=tuple(
                RowReview(
                    row=r["row"],
                    role=r["role"],
                    passes=int(r["passes"]),
                    metres_driven=float(r["metres_driven"]),
                    confident_share=r["confident_share"],
                    events=int(r["events"]),
                    event_s=float(r["event_s"]),
                    confident_share_by_model=tuple(r.get("confident_share_by_model", ())),
                )
                for r in report["rows"]
            ),
            warnings=tuple(report["warnings"]),
            notes=tuple(notes),
            models=tuple(m["name"] for m in report["models"]),
            disagreements=(
                None if report.get("disagreements") is None else len(report["disagreements"])
            ),
            agreement_share=report.get("agreement_share"),
        )


@dataclass(frozen=True)
class SeasonRow:
    """One row over the season: its confident share in each run (None: not driven), events."""

    row: str
    confident_share: tuple[float | None, ...]
    events_total: int


@dataclass(frozen=True)
class WorseRow:
    """A row whose latest confident share fell below its median over the earlier runs."""

    row: str
    before: float
    latest: float
    run: str


@dataclass(frozen=True)
class SeasonSummary:
    """A season as the CLI reports it: runs in time order, rows x runs, the rows that got worse."""

    out_dir: Path
    runs: tuple[str, ...]
    rows: tuple[SeasonRow, ...]
    worse: tuple[WorseRow, ...]
    events: int
    failed: tuple[str, ...]  # 'run: why' for each run that could not be reviewed
    warnings: tuple[str, ...] = ()  # what the runs' reviews noticed (an old run, a shift)

    @classmethod
    def from_report(
        cls, out_dir: Path, report: dict[str, Any], failed: tuple[str, ...] = ()
    ) -> SeasonSummary:
        """From a season directory, its season.json, and the runs that failed."""
        return cls(
            out_dir=Path(out_dir),
            runs=tuple(r["run"] for r in report["runs"]),
            rows=tuple(
                SeasonRow(
                    row=r["row"],
                    confident_share=tuple(r["confident_share"]),
                    events_total=int(r["events_total"]),
                )
                for r in report["rows"]
            ),
            worse=tuple(
                WorseRow(row=w["row"], before=w["before"], latest=w["latest"], run=w["run"])
                for w in report["worse"]
            ),
            events=int(report["events"]),
            failed=tuple(failed),
            warnings=tuple(w for w in report.get("warnings", []) if w not in failed),
        )
