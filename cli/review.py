"""`agrilog review` and `agrilog season`: whole runs and whole seasons for the field engineer.

Heavy library modules are imported inside the commands, so `agrilog --help` stays quick.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from ._common import (
    JsonFlag,
    console,
    print_json,
    print_warnings,
    progress_bar,
    refuse_bad_input,
    refuse_bad_output,
    reported_errors,
)
from .choices import TableFormat
from .options import (
    AllowLabelMismatch,
    FieldRows,
    Force,
    MinEvent,
    ModelDir,
    Quiet,
    ReviewShift,
    Rule,
    Scheduler,
    Workers,
)

if TYPE_CHECKING:
    from agrilog.review.summary import ReviewSummary, SeasonSummary


def review_command(
    runs: Annotated[
        list[Path], typer.Argument(help="Run directories written by `agrilog ingest`.")
    ],
    model: Annotated[
        list[Path],
        typer.Option(
            "--model",
            "-m",
            help="Model directory; repeat it to see each model's delta, and where the first "
            "two agree.",
        ),
    ],
    field: FieldRows,
    out: Annotated[Path, typer.Option("--out", "-o", help="Report directory to write.")],
    min_event: MinEvent = 0.5,
    shift: ReviewShift = None,
    allow_label_mismatch: AllowLabelMismatch = False,
    table_format: Annotated[
        TableFormat | None,
        typer.Option(
            "--format", help="Also write the event list and the timeline as csv (parquet always)."
        ),
    ] = None,
    rule: Rule = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Every pass over every row, the low-confidence events and their likely causes: report.html."""
    refuse_bad_input(model, "model")
    refuse_bad_output(out, force=force)
    from agrilog.review.review import review_runs

    with reported_errors(), progress_bar("reviewing", enabled=not (quiet or as_json)) as progress:
        result = review_runs(
            runs,
            model,
            field,
            out,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            min_event_s=min_event,
            formats=["parquet"] if table_format is None else ["parquet", table_format],
            rule=rule,
            force=force,
            progress=progress,
        )
    summary = result.summary
    if as_json:
        print_json(review_json(summary))
    else:
        print_review_summary(summary)


def review_json(review: ReviewSummary) -> dict[str, Any]:
    """`review --json` (schemas/cli-review.schema.json)."""
    return {
        "out": str(review.out_dir),
        "runs": list(review.runs),
        "models": list(review.models),
        "events": review.events,
        "rows": {
            r.row: {
                "confident_share": r.confident_share,
                "confident_share_by_model": list(r.confident_share_by_model),
                "events": r.events,
            }
            for r in review.rows
        },
        "notes": list(review.notes),
        "warnings": list(review.warnings),
    }


def print_review_summary(review: ReviewSummary) -> None:
    """One line per row: passes, metres, confident in-row share (by each model), events."""
    compared = len(review.models) > 1
    shares = [f"δ≥0.5 {name}" for name in review.models] if compared else ["in-row core δ≥0.5"]
    table = Table(
        "row",
        "role",
        "passes",
        "metres",
        *shares,
        "events",
        "event time",
        title=f"review of {', '.join(review.runs)}"
        + (f" (events by {review.models[0]})" if compared else ""),
    )
    for r in review.rows:
        by_model = r.confident_share_by_model if compared else (r.confident_share,)
        table.add_row(
            r.row,
            r.role or "-",
            str(r.passes),
            f"{r.metres_driven:.0f}",
            *("-" if share is None else f"{share:.0%}" for share in by_model),
            str(r.events),
            f"{r.event_s:.1f} s",
        )
    console.print(table)
    if review.disagreements is not None:
        first, second = review.models[:2]
        agree = "-" if review.agreement_share is None else f"{review.agreement_share:.0%}"
        console.print(
            f"{first} and {second} agree on {agree} of the in-row core time; "
            f"{review.disagreements} stretch{'' if review.disagreements == 1 else 'es'} where "
            "one trusts the tracking and the other not "
            "(listed in the report)",
            markup=False,
        )
    for note in review.notes:
        console.print(f"[yellow]note:[/] {note}")
    print_warnings(review.warnings)
    console.print(f"[green]report:[/] {review.out_dir / 'report.html'}")


def season_command(
    runs: Annotated[list[str], typer.Argument(help="Run directories, folders of runs or globs.")],
    model: ModelDir,
    field: FieldRows,
    out: Annotated[Path, typer.Option("--out", "-o", help="Season directory to write.")],
    min_event: MinEvent = 0.5,
    shift: ReviewShift = None,
    allow_label_mismatch: AllowLabelMismatch = False,
    rule: Rule = None,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Rows x runs: confident in-row time, events per row, the rows that got worse: season.html."""
    refuse_bad_input(model, "model")
    refuse_bad_output(out, force=force)
    from agrilog.review.season import season

    from ._common import exit_on_failures

    with reported_errors(), progress_bar("runs", enabled=not (quiet or as_json)) as progress:
        result = season(
            runs,
            model,
            field,
            out,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            min_event_s=min_event,
            rule=rule,
            workers=workers,
            scheduler=scheduler,
            force=force,
            progress=progress,
        )
    summary = result.summary
    if as_json:
        print_json(season_json(summary))
    else:
        print_season_summary(summary)
    exit_on_failures(result.outcomes)


def season_json(season: SeasonSummary) -> dict[str, Any]:
    """`season --json` (schemas/cli-season.schema.json)."""
    return {
        "out": str(season.out_dir),
        "runs": list(season.runs),
        "events": season.events,
        "worse": [w.row for w in season.worse],
        "failed": list(season.failed),
        "warnings": list(season.warnings),
    }


def print_season_summary(season: SeasonSummary) -> None:
    """Rows x runs of confident in-row share, the events per row, and the rows that got worse."""
    table = Table(
        "row",
        *season.runs,
        "events",
        title="season: in-row core time with δ ≥ 0.5, per run",
    )
    for r in season.rows:
        cells = ["-" if s is None else f"{s:.0%}" for s in r.confident_share]
        table.add_row(r.row, *cells, str(r.events_total))
    console.print(table)
    for w in season.worse:
        console.print(f"[yellow]worse:[/] row {w.row}: {w.before:.0%} -> {w.latest:.0%}")
    console.print(f"[green]season:[/] {season.out_dir / 'season.html'}")
    print_warnings(season.warnings)
