"""`agrilog fuse`: what the robot would have steered by, LiDAR, GNSS or the fusion by delta."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Column, Table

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
from .choices import DEFAULT_FUSION, Fusion
from .options import (
    AllowLabelMismatch,
    FieldRows,
    Force,
    ModelDir,
    Quiet,
    ReviewShift,
    Rule,
    RunDir,
    more_than_zero,
)

if TYPE_CHECKING:
    from agrilog.navigation.replay import FusionResult


def fuse_command(
    run: RunDir,
    model: ModelDir,
    field: FieldRows,
    out: Annotated[Path, typer.Option("--out", "-o", help="Report directory to write.")],
    row: Annotated[
        list[str] | None,
        typer.Option(
            "--row",
            "-r",
            help="Row id to replay; repeat it, or all-test. Default: every row the run drives.",
        ),
    ] = None,
    shift: ReviewShift = None,
    allow_label_mismatch: AllowLabelMismatch = False,
    smooth: Annotated[
        float | None,
        typer.Option(
            callback=more_than_zero,
            help="Fuse with a causally smoothed delta (time constant, seconds, > 0).",
        ),
    ] = None,
    hold: Annotated[
        float,
        typer.Option(
            min=0, help="Seconds over which a lost LiDAR's last offset from GNSS fades out."
        ),
    ] = 1.0,
    truth: Annotated[
        Path | None,
        typer.Option(
            help="Ground truth, parquet or CSV, one row per cloud stamp: stamp_ns (integer ns, "
            "the run's clock), track_row (the field's row id), lateral_m (metres, positive when "
            "base_link is left of the row's line, the line taken the way the robot faces), "
            "heading_dev_rad (yaw minus the line's direction, radians). Default: the "
            "truth.parquet beside a simulated log."
        ),
    ] = None,
    rule: Rule = None,
    fusion: Annotated[
        Fusion,
        typer.Option(
            help="The blend behind fused_*: paper (equation (3), weight delta) or variance "
            "(inverse-variance, the LiDAR's variance from the tracker's own recent spread against "
            "GNSS, times delta). Both are reported."
        ),
    ] = DEFAULT_FUSION,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Replay the hybrid navigation: LiDAR row tracking, GNSS tracking, and their fusion by delta."""
    refuse_bad_input(model, "model")
    refuse_bad_output(out, force=force)
    from agrilog.navigation.replay import replay

    quiet = quiet or as_json
    with reported_errors(), progress_bar("scoring, then tracking", enabled=not quiet) as progress:
        result = replay(
            run,
            model,
            field,
            row or [],
            out,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            smooth_tau=smooth,
            truth_path=truth,
            hold_s=hold,
            rule=rule,
            fusion=fusion,
            force=force,
            progress=progress,
        )
    if as_json:
        print_json(fusion_json(result))
    else:
        print_fusion(result)


def fusion_json(result: FusionResult) -> dict[str, Any]:
    """`fuse --json`: where the report is, and report.json itself (schemas/cli-fuse)."""
    return {
        "report_dir": str(result.out_dir),
        "html": str(result.out_dir / "report.html"),
        "report": result.report,
    }


FUSE_LEGEND = """\
  seen        share of the row's frames (its in-row
              core and the transitions at its ends)
              the LiDAR tracked
lateral RMS errors against the truth, in cm:
  L/G/F       LiDAR, GNSS and fused, in the in-row
              core, on the frames the LiDAR tracked
  paper/var   fused in the in-row core, every frame,
              by each blend (F is the blend of --fusion)
  ends F      fused over the row and its ends, on
              the frames the LiDAR tracked (the
              report's "row and ends" F)
and two more, in cm, that need no truth:
  map off     median LiDAR minus GNSS lateral in the
              in-row core (the surveyed row's offset)
  handover    largest jump the blend adds at the
              row ends"""


def _cm(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def print_fusion(result: FusionResult) -> None:
    """One line per pass: RMS lateral errors in cm where there is a truth."""
    from agrilog.navigation.replay import SIGNALS

    heading = result.summary
    # On a narrow terminal the numbers fold rather than end in an ellipsis; the legend is
    # printed below the table in short lines of its own.
    table = Table(
        *(
            Column(name, overflow="fold")
            for name in (
                "row",
                "pass",
                "seen",
                "L/G/F",
                "paper/var",
                "ends F",
                "map off",
                "handover",
            )
        ),
        title=f"fusion replay of {heading.run} ({heading.fusion} blend, delta {heading.delta})",
    )
    for p in result.passes:
        ends, inside = p.errors.get("row"), p.errors.get("in_row")
        table.add_row(
            p.row_id,
            str(p.index + 1),
            "-" if p.lidar_coverage is None else f"{p.lidar_coverage:.0%}",
            "-" if inside is None else "/".join(_cm(inside.rms_lateral_m[s]) for s in SIGNALS),
            "-"
            if inside is None
            else "/".join(_cm(inside.all_rms_lateral_m.get(k)) for k in ("paper", "variance")),
            "-" if ends is None else _cm(ends.rms_lateral_m.get("fused")),
            _cm(p.lidar_minus_gnss_m),
            _cm(p.handover_step_m),
        )
    console.print(table)
    console.print(FUSE_LEGEND, highlight=False)
    if result.passes and not any(p.errors for p in result.passes):
        console.print(
            "L/G/F, paper/var and ends F are '-': this run has no truth (give one with --truth)",
            highlight=False,
        )
    console.print(f"[green]report:[/] {result.out_dir / 'report.html'}")
    print_warnings(heading.warnings)
