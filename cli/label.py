"""`agrilog label`: in-row / U-turn labels and a Hough-image dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from ._common import (
    JsonFlag,
    console,
    exit_on_failures,
    print_json,
    print_warnings,
    progress_bar,
    reported_errors,
)
from .choices import HOUGH_DEFAULTS, LABEL_DEFAULTS, NETWORK_SIZES, DatasetFormat, Position, Scaling
from .options import Force, Quiet, Scheduler, Workers, a_right_angle_at_most

if TYPE_CHECKING:
    from agrilog.labels.summary import DatasetSummary


def _network_size(size: int) -> int:
    if size not in NETWORK_SIZES:
        sizes = ", ".join(map(str, NETWORK_SIZES))
        raise typer.BadParameter(f"{size}: expected {sizes} (the sizes the network takes)")
    return size


def _positive(metres: float) -> float:
    if not metres > 0:
        raise typer.BadParameter(f"{metres:g}: the region must be more than 0 m")
    return metres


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
            help="The field's rows (GeoJSON, CSV, GeoPackage, Shapefile or KML): one for all "
            "runs, or repeated, one per run in order (a folder's runs come sorted by name; the "
            "summary says which field labelled which).",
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
        float,
        typer.Option(
            callback=a_right_angle_at_most,
            help="Largest angle (deg, more than 0, at most 90) between heading and row for normal.",
        ),
    ] = LABEL_DEFAULTS["heading_gate_deg"],
    headland_margin: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="Metres of headland past the end points that count as transition (paper: 0).",
        ),
    ] = LABEL_DEFAULTS["headland_margin_m"],
    sight_share: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Headland frames whose region of interest lies at least this share inside the "
            "rows count as transition, not U-turn (0: off, the paper's rule).",
        ),
    ] = LABEL_DEFAULTS["sight_share"],
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the default roles and the validation balancing.")
    ] = LABEL_DEFAULTS["seed"],
    hough_size: Annotated[
        int,
        typer.Option(
            help="Hough image size (n_rho = n_theta): 32, 64, 128 or 256, the sizes the paper's "
            "network takes.",
            callback=_network_size,
        ),
    ] = HOUGH_DEFAULTS["size"],
    roi_ahead: Annotated[
        float,
        typer.Option(help="Region of interest: metres ahead of the sensor.", callback=_positive),
    ] = HOUGH_DEFAULTS["roi_ahead_m"],
    roi_half_width: Annotated[
        float,
        typer.Option(help="Region of interest: metres to each side.", callback=_positive),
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
    from agrilog.labels.config import LabelConfig
    from agrilog.labels.label import label_runs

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
    summary = result.summary
    if as_json:
        print_json(dataset_json(summary))
    else:
        print_dataset_summary(summary)
    exit_on_failures(result.failures)


def print_dataset_summary(dataset: DatasetSummary) -> None:
    """Counts per split and label, and the balancing."""
    console.print(
        f"[green]wrote[/] {dataset.dataset_dir}  ({dataset.samples} samples, {dataset.format})"
    )
    table = Table("split", "normal", "transition", "anomalous", title="samples")
    for split, counts in dataset.counts.items():
        table.add_row(
            split, *(str(n) for n in (counts.normal, counts.transition, counts.anomalous))
        )
    console.print(table)
    b = dataset.balance
    console.print(
        f"  validation balanced 50/50: {b.kept_each} of each "
        f"(from {b.normal_before} normal, {b.anomalous_before} anomalous)"
    )
    if dataset.sight_share > 0:
        console.print(
            f"  row ends: {dataset.sight_transitions} frames past a row end still see the rows "
            f"(--sight-share {dataset.sight_share:g}): transition, not anomalous"
        )
    roles = ", ".join(f"{r.id}={r.role}" for r in dataset.rows)
    console.print(f"  rows: {roles}")
    for run, field in dataset.pairs:  # a folder's runs come sorted: say which field took which
        console.print(f"  {run} labelled with {field}")
    if dataset.preview_files:
        console.print(f"  preview: {', '.join(map(str, dataset.preview_files))}")
    # Failures ("left out ...") are listed on their own.
    print_warnings([w for w in dataset.warnings if not w.startswith("left out ")])


def dataset_json(dataset: DatasetSummary) -> dict[str, Any]:
    """`label --json` (schemas/cli-label.schema.json)."""
    b = dataset.balance
    return {
        "dataset_dir": str(dataset.dataset_dir),
        "samples": dataset.samples,
        "sight_transitions": dataset.sight_transitions,
        "format": dataset.format,
        "counts": {split: counts.as_dict() for split, counts in dataset.counts.items()},
        "balance": {
            "val_normal_before": b.normal_before,
            "val_anomalous_before": b.anomalous_before,
            "val_each": b.kept_each,
        },
        "rows": [{"id": r.id, "role": r.role} for r in dataset.rows],
        "warnings": list(dataset.warnings),
        "failures": [{"name": f.name, "error": f.error} for f in dataset.failures],
    }
