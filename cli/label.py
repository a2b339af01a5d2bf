"""`agrilog label`: in-row / U-turn labels and a Hough-image dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from ._common import JsonFlag, console, exit_on_failures, print_json, progress_bar, reported_errors
from .choices import HOUGH_DEFAULTS, LABEL_DEFAULTS, DatasetFormat, Position, Scaling
from .options import Force, Quiet, Scheduler, Workers

if TYPE_CHECKING:
    from agrilog.labels.label import LabelResult


def label_command(
    runs: Annotated[
        list[Path],
        typer.Argument(
            help="Run directories written by `agrilog ingest`, folders of runs, or globs."
        ),
    ],
    field: Annotated[
        list[Path],
        typer.Option(
            "--field",
            "-f",
            help="Rows as GeoJSON LineStrings (or CSV of end points): one for all runs, "
            "or repeated, one per run in order.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset directory to write.")],
    format: Annotated[
        DatasetFormat, typer.Option("--format", help="Samples as parquet or npz.")
    ] = "parquet",
    shift: Annotated[
        float,
        typer.Option(min=0.0, help="Metres the row end points move inwards for normal samples."),
    ] = LABEL_DEFAULTS["shift_m"],
    position: Annotated[
        Position, typer.Option(help="Label from the sensor's position or the base's.")
    ] = LABEL_DEFAULTS["position"],
    heading_gate: Annotated[
        float, typer.Option(help="Largest angle (deg) between heading and row for normal.")
    ] = LABEL_DEFAULTS["heading_gate_deg"],
    headland_margin: Annotated[
        float,
        typer.Option(
            help="Metres of headland past the end points that count as transition (paper: 0)."
        ),
    ] = LABEL_DEFAULTS["headland_margin_m"],
    sight_share: Annotated[
        float,
        typer.Option(
            help="Headland frames whose region of interest lies this share inside the rows "
            "count as transition (0: off, the paper's rule)."
        ),
    ] = LABEL_DEFAULTS["sight_share"],
    seed: Annotated[
        int, typer.Option(help="Seed of the default roles and the validation balancing.")
    ] = LABEL_DEFAULTS["seed"],
    hough_size: Annotated[
        int, typer.Option(help="Hough image size (n_rho = n_theta).")
    ] = HOUGH_DEFAULTS["size"],
    roi_ahead: Annotated[
        float, typer.Option(help="Region of interest: metres ahead of the sensor.")
    ] = HOUGH_DEFAULTS["roi_ahead_m"],
    roi_half_width: Annotated[
        float, typer.Option(help="Region of interest: metres to each side.")
    ] = HOUGH_DEFAULTS["roi_half_width_m"],
    scaling: Annotated[
        Scaling,
        typer.Option(
            help="Hough votes to [0, 1]: log (default), sqrt or linear, one scale per dataset."
        ),
    ] = HOUGH_DEFAULTS["scaling"],
    preview: Annotated[
        bool, typer.Option("--preview", help="Also write sample sheet, map and labels.geojson.")
    ] = False,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Label every frame normal / transition / anomalous from the rows' end points and write Hough images."""
    from agrilog.fleet import expand_runs
    from agrilog.hough.transform import HoughParams
    from agrilog.labels.label import LabelConfig, label_runs

    quiet = quiet or as_json
    with reported_errors():
        config = LabelConfig(
            shift_m=shift,
            position=position,
            heading_gate_deg=heading_gate,
            headland_margin_m=headland_margin,
            sight_share=sight_share,
            seed=seed,
        )  # type: ignore[arg-type]
        hough = HoughParams(
            n_theta=hough_size,
            n_rho=hough_size,
            x_range=(0.0, roi_ahead),
            y_half_width=roi_half_width,
            scaling=scaling,
        )
        with progress_bar("Hough images", enabled=not quiet) as progress:
            result = label_runs(
                expand_runs(runs),
                field,
                out,
                config=config,
                hough=hough,
                fmt=format,
                preview=preview,
                force=force,
                workers=workers,
                scheduler=scheduler,
                progress=progress,
            )
    if as_json:
        print_json(dataset_json(result))
    else:
        print_dataset_summary(result)
    exit_on_failures(result.failures)


def print_dataset_summary(result: LabelResult) -> None:
    """Counts per split and label, and the balancing."""
    m = result.manifest
    console.print(f"[green]wrote[/] {result.out_dir}  ({m['samples']} samples, {m['format']})")
    table = Table("split", "normal", "transition", "anomalous", title="samples")
    for split, counts in m["counts"].items():
        table.add_row(split, *(str(counts[k]) for k in ("normal", "transition", "anomalous")))
    console.print(table)
    b = m["balance"]
    console.print(
        f"  validation balanced 50/50: {b['val_each']} of each "
        f"(from {b['val_normal_before']} normal, {b['val_anomalous_before']} anomalous)"
    )
    roles = ", ".join(f"{r['id']}={r['role']}" for r in m["rows"])
    console.print(f"  rows: {roles}")
    for warning in m["warnings"]:
        if not warning.startswith("left out "):  # failures are listed on their own
            console.print(f"[yellow]warning:[/] {warning}")


def dataset_json(result: LabelResult) -> dict[str, Any]:
    """`label --json` (schemas/cli-label.schema.json)."""
    m = result.manifest
    return {
        "dataset_dir": str(result.out_dir),
        "samples": m["samples"],
        "format": m["format"],
        "counts": m["counts"],
        "balance": m["balance"],
        "rows": [{"id": r["id"], "role": r["role"]} for r in m["rows"]],
        "warnings": m["warnings"],
        "failures": [{"name": o.name, "error": o.error} for o in result.failures],
    }
