"""`agrilog calibrate`: refit a model's decision rules on a new field's run, without training."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ._common import JsonFlag, console, print_json, progress_bar, reported_errors
from .options import Force, Quiet

if TYPE_CHECKING:
    from agrilog.model.recalibrate import CalibrateResult


def calibrate_command(
    model: Annotated[Path, typer.Argument(help="Model directory written by `agrilog train`.")],
    runs: Annotated[
        list[Path], typer.Argument(help="Runs of the new field or sensor (`agrilog ingest`).")
    ],
    field: Annotated[
        Path, typer.Option("--field", "-f", help="The new field's rows, to label the runs' frames.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="New model directory to write.")],
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Refit th, the spreads and the steady rule on the runs' own labels; the network is kept."""
    from agrilog.model.recalibrate import calibrate_model

    with reported_errors(), progress_bar("scoring", enabled=not (quiet or as_json)) as progress:
        result = calibrate_model(model, runs, field, out, force=force, progress=progress)
    if as_json:
        print_json(calibrate_json(result))
        return
    summary = calibrate_json(result)
    counts = summary["counts"]
    console.print(
        f"[green]wrote[/] {result.out_dir}  (from {counts['normal']} normal and "
        f"{counts['anomalous']} anomalous frames; their ranking AUC {result.auc:.3f})"
    )
    for kind in ("before", "after"):
        r = summary[kind]
        steady = r.get("steady") or {}
        centre = f", steady centre {steady['centre']:.3g}" if steady else ""
        console.print(f"  {kind}: th {r['threshold']:.4g}{centre} (default rule {r['kind']})")


def calibrate_json(result: CalibrateResult) -> dict[str, Any]:
    """`calibrate --json` (schemas/cli-calibrate.schema.json)."""
    calibration = result.after.calibration or {}
    return {
        "model_dir": str(result.out_dir),
        "auc": result.auc,
        "counts": calibration.get("counts", {}),
        "before": result.before.as_dict(),
        "after": result.after.as_dict(),
        "warnings": result.manifest["warnings"],
    }
