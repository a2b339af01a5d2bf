"""`agrilog export`: the run with its confidence as MCAP for Foxglove, and a table for PlotJuggler."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._common import JsonFlag, console, print_json, progress_bar, reported_errors


def export_command(
    run: Annotated[Path, typer.Argument(help="Run directory written by `agrilog ingest`.")],
    model: Annotated[Path, typer.Option("--model", "-m", help="Model directory.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="MCAP file to write; the timeline goes beside it.")
    ] = Path("review.mcap"),
    field: Annotated[
        Path | None,
        typer.Option("--field", "-f", help="The field's rows: adds the frames' labels."),
    ] = None,
    shift: Annotated[float, typer.Option(help="Labels: metres the end points move in.")] = 5.0,
    force: Annotated[bool, typer.Option("--force", help="Replace OUT if it exists.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    as_json: JsonFlag = False,
) -> None:
    """Clouds, poses, labels, score and delta as MCAP channels (Foxglove) and a parquet timeline."""
    from agrilog.review.review_log import export_review

    quiet = quiet or as_json
    with reported_errors(), progress_bar("scoring", enabled=not quiet) as progress:
        result = export_review(
            run, model, out, field_path=field, shift=shift, force=force, progress=progress
        )
    if as_json:
        print_json(
            {
                "mcap": str(result.mcap),
                "timeline": str(result.timeline),
                "frames": result.frames,
                "topics": list(result.topics),
            }
        )
        return
    console.print(
        f"[green]wrote[/] {result.mcap} ({result.frames} frames; {', '.join(result.topics)})\n"
        f"      {result.timeline} (t in seconds, then one column per signal)"
    )
