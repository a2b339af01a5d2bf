"""`agrilog calibrate`: refit a model's decision rules on a new field's run, without training."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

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
from .options import Force, ModelArg, Quiet

if TYPE_CHECKING:
    from agrilog.model.summary import CalibrateSummary


def calibrate_command(
    model: ModelArg,
    runs: Annotated[
        list[Path], typer.Argument(help="Runs of the new field or sensor (`agrilog ingest`).")
    ],
    field: Annotated[
        Path, typer.Option("--field", "-f", help="The new field's rows, to label the runs' frames.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="New model directory to write.")],
    row: Annotated[
        list[str] | None,
        typer.Option(
            "--row",
            "-r",
            help="Calibrate on this row's frames only (its in-row frames and the U-turn after "
            "it); repeat it, or all-train, all-val. Default: every row. Leave out the rows you "
            "will evaluate.",
        ),
    ] = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Refit th, the spreads and the steady rule on the runs' own labels; the network is kept."""
    refuse_bad_input(model, "model")
    from agrilog.manifest import refuse_output_in_place

    with reported_errors():
        refuse_output_in_place(out, model, "the model being calibrated")
    refuse_bad_output(out, force=force)
    from agrilog.model.recalibrate import calibrate_model

    with reported_errors(), progress_bar("scoring", enabled=not (quiet or as_json)) as progress:
        result = calibrate_model(
            model, runs, field, out, rows=row or (), force=force, progress=progress
        )
    summary = result.summary
    if as_json:
        print_json(calibrate_json(summary))
        return
    console.print(
        f"[green]wrote[/] {summary.model_dir}  (from {summary.normal} normal and "
        f"{summary.anomalous} anomalous frames; their ranking AUC {summary.auc:.3f})"
    )
    for kind, rule in (("before", summary.before), ("after", summary.after)):
        steady = rule.steady  # its centre is a log score: said as the score, as train says it
        centre = "" if steady is None else f", steady delta 0.5 at score {steady.score_at(0.5):.4g}"
        console.print(f"  {kind}: th {rule.threshold:.4g}{centre} (default rule {rule.kind})")
    if summary.health_frames is not None:
        console.print(f"  health envelope refitted on {summary.health_frames} normal frames")
    print_warnings(summary.added_warnings)


def calibrate_json(summary: CalibrateSummary) -> dict[str, Any]:
    """`calibrate --json` (schemas/cli-calibrate.schema.json)."""
    return {
        "model_dir": str(summary.model_dir),
        "auc": summary.auc,
        "counts": {"normal": summary.normal, "anomalous": summary.anomalous},
        "before": summary.before.as_dict(),
        "after": summary.after.as_dict(),
        "warnings": list(summary.warnings),
        "health_frames": summary.health_frames,
    }
