"""`agrilog export`: the run with its confidence as MCAP for Foxglove, and a table for PlotJuggler."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._common import (
    JsonFlag,
    console,
    print_json,
    print_warnings,
    progress_bar,
    refuse_bad_input,
    reported_errors,
)
from .options import AllowLabelMismatch, Force, ModelDir, Quiet, ReviewShift, Rule, RunDir


def export_command(
    run: RunDir,
    model: ModelDir,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="MCAP file to write; the timeline goes beside it.")
    ] = Path("review.mcap"),
    field: Annotated[
        Path | None,
        typer.Option("--field", "-f", help="The field's rows: adds the frames' labels."),
    ] = None,
    shift: ReviewShift = None,
    allow_label_mismatch: AllowLabelMismatch = False,
    rule: Rule = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Clouds, poses, labels, score and delta as MCAP channels (Foxglove) and a parquet timeline."""
    refuse_bad_input(model, "model")
    from agrilog.review.review_log import export_review

    quiet = quiet or as_json
    with reported_errors(), progress_bar("scoring", enabled=not quiet) as progress:
        result = export_review(
            run,
            model,
            out,
            field_path=field,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            rule=rule,
            force=force,
            progress=progress,
        )
    if as_json:
        print_json(
            {
                "mcap": str(result.mcap),
                "timeline": str(result.timeline),
                "frames": result.frames,
                "topics": list(result.topics),
                "warnings": list(result.warnings),
            }
        )
        return
    print_warnings(result.warnings)
    events = " and events" if "/agrilog/events" in result.topics else ""
    console.print(
        f"[green]wrote[/] {result.mcap} ({result.frames} frames, {len(result.topics)} topics: "
        f"clouds, pose, delta{events}; `--json` lists them)\n"
        f"      {result.timeline} (its timeline: t in seconds, then one column per signal)"
    )
