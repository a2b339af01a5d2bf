"""`agrilog evaluate`: the confidence delta against the in-row flag on rows the model never saw."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich import box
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
    from agrilog.evaluation.evaluate import EvaluateResult


def evaluate_command(
    run: RunDir,
    model: ModelDir,
    field: FieldRows,
    row: Annotated[
        list[str],
        typer.Option(
            "--row", "-r", help="Row id to review; repeat it, or all-test for every test row."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Report directory to write.")],
    shift: ReviewShift = None,
    allow_label_mismatch: AllowLabelMismatch = False,
    smooth: Annotated[
        float | None,
        typer.Option(
            callback=more_than_zero,
            help="Also report a causally smoothed delta (time constant, seconds, > 0).",
        ),
    ] = None,
    rule: Rule = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Score the run and review each pass over the rows: report.json, timeline, map, report.html."""
    refuse_bad_input(model, "model")
    refuse_bad_output(out, force=force)
    from agrilog.evaluation.evaluate import evaluate

    quiet = quiet or as_json
    with reported_errors(), progress_bar("scoring", enabled=not quiet) as progress:
        result = evaluate(
            run,
            model,
            field,
            row,
            out,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            smooth_tau=smooth,
            rule=rule,
            force=force,
            progress=progress,
        )
    if as_json:
        print_json(review_json(result))
    else:
        print_review(result)


def review_json(result: EvaluateResult) -> dict[str, Any]:
    """`evaluate --json`: where the report is, and report.json itself (schemas/cli-evaluate)."""
    return {
        "report_dir": str(result.out_dir),
        "html": str(result.out_dir / "report.html"),
        "report": result.report,
    }


def _cell(value: float | None, kind: str) -> str:
    if value is None:
        return "-"
    return f"{value:.1%}" if kind == "%" else f"{value:+.1f}{kind}"


def print_review(result: EvaluateResult) -> None:
    """One line per row pass (leads > 0: delta crossed 0.5 before the flag changed)."""
    heading = result.summary
    table = Table(
        "row",
        "pass",
        "delta",
        Column("rise lead", no_wrap=True),  # seconds (metres)
        "fall\nlead",
        "in-row core\nδ≥0.5",
        "U-turn\nδ<0.5",
        "flicker",
        "AUC",
        title=f"review of {heading.run} (flag: {heading.flag_source})",
        box=box.SIMPLE_HEAD,  # no vertical rules: the table fits 80 columns
        pad_edge=False,
        collapse_padding=True,
        caption=(
            "delta: each rule's raw delta (* the one the run's delta uses)"
            + ("; τ: smoothed" if any(p.smoothed is not None for p in result.passes) else "")
            + "\nleads > 0: delta crossed 0.5 before the flag changed; flicker: extra crossings"
        ),
    )
    for p in result.passes:
        # each rule the model holds on its raw delta, the one behind delta first and marked
        rules = dict(sorted((p.by_rule or {}).items(), key=lambda kv: kv[0] != heading.rule))
        variants = [
            (kind + (" *" if kind == heading.rule else ""), m) for kind, m in rules.items()
        ] or [("", p.metrics)]
        if p.smoothed is not None:
            variants.append((f"τ {p.smooth_tau:g} s", p.smoothed))
        for name, m in variants:
            table.add_row(
                p.row_id,
                str(p.index + 1),
                name,
                _cell(m.rise_lead_s, " s")
                + ("" if m.rise_lead_m is None else f" ({_cell(m.rise_lead_m, ' m')})"),
                _cell(m.fall_lead_s, " s"),
                _cell(m.in_row_confident, "%"),
                _cell(m.uturn_unconfident, "%"),
                str(m.extra_crossings),
                "-" if m.auc is None else f"{m.auc:.3f}",
            )
    console.print(table)
    console.print(f"[green]report:[/] {result.out_dir / 'report.html'}")
    print_warnings(heading.warnings)
