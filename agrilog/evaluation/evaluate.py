"""`agrilog evaluate`: score a run, cut out the passes over the chosen rows, and report them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError
from agrilog.evaluation.opening import open_scored_run
from agrilog.evaluation.passes import PassReport, causal_smooth, pass_metrics
from agrilog.geo.field import Field
from agrilog.manifest import (
    atomic_output_dir,
    check_output_dir,
    manifest_header,
    sha256_of,
    write_manifest,
)
from agrilog.model.score import with_rule
from agrilog.model.store import MODEL_MANIFEST, Model
from agrilog.progress import ProgressFn
from agrilog.runs.run import RUN_MANIFEST, Run


@dataclass(frozen=True)
class EvaluateSummary:
    """What the CLI prints above and below the passes: the run, the flag's source, warnings."""

    run: str
    flag_source: str
    warnings: tuple[str, ...]
    rule: str  # the decision rule behind each pass's delta

    @classmethod
    def from_report(cls, report: dict[str, Any]) -> EvaluateSummary:
        """From report.json."""
        return cls(
            str(report["run"]),
            str(report["flag_source"]),
            tuple(report["warnings"]),
            str(report["config"]["rule"]),
        )


@dataclass(frozen=True)
class EvaluateResult:
    """What `evaluate` wrote."""

    out_dir: Path
    report: dict[str, Any]
    passes: list[PassReport]

    @property
    def summary(self) -> EvaluateSummary:
        """The report's typed heading, what the CLI prints with the passes."""
        return EvaluateSummary.from_report(self.report)


def check_smooth_tau(smooth_tau: float | None) -> None:
    """Refuse a smoothing time constant that is not positive."""
    if smooth_tau is not None and smooth_tau <= 0:
        raise ConfigError(f"--smooth {smooth_tau}: the time constant must be positive (seconds)")


def review_inputs(run: Run, model_path: Path, field: Field) -> dict[str, dict[str, str]]:
    """The run, model and field a report was made from, with their sha256."""
    model_path = Path(model_path)
    return {
        "run": {"path": str(run.path), "sha256": sha256_of(run.path / RUN_MANIFEST)},
        "model": {"path": str(model_path), "sha256": sha256_of(model_path / MODEL_MANIFEST)},
        "field": {"path": str(field.path), "sha256": sha256_of(field.path)},
    }


def _shifted_end_times(frames: pd.DataFrame, length: float, shift: float) -> list[float]:
    """When the pass crosses each shifted end point: the last frame short of it, once a crossing.

    A frame exactly on the mark counts as past it (a sign of 0 would count it twice), and a
    frame without a position along the row neither starts nor ends a crossing.
    """
    placed = frames["along_m"].notna().to_numpy()
    along, t = frames["along_m"].to_numpy()[placed], frames["t_s"].to_numpy()[placed]
    out = []
    for mark in (shift, length - shift):
        past = along >= mark
        out += [float(t[i]) for i in np.flatnonzero(past[1:] != past[:-1])]
    return out


def evaluate(
    run_path: Path,
    model_path: Path,
    field_path: Path,
    rows: Sequence[str],
    out_dir: Path,
    *,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    smooth_tau: float | None = None,
    rule: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> EvaluateResult:
    """Evaluate delta against the in-row flag over each pass of the chosen rows.

    `shift` None evaluates at the model's own labelling shift (evaluation.opening). delta is
    the named rule's (None: the model's default); every rule the model holds is also reported
    side by side, on its raw delta, in each pass's `rules`.
    """
    check_smooth_tau(smooth_tau)
    if not rows:
        raise ConfigError("name at least one --row (or --row all-test)")
    check_output_dir(out_dir, force=force, manifest="report.json", kind="report")
    opened = open_scored_run(
        run_path,
        [model_path],
        field_path,
        rows=rows,
        shift=shift,
        allow_label_mismatch=allow_label_mismatch,
        rule=rule,
        what="evaluate",
        progress=progress,
    )
    run, model, field, shift = opened.run, opened.models[0], opened.field, opened.shift
    assert field is not None  # a field path was given
    kind = model.rule.kind_of(rule)
    kinds = model.rule.available()
    # every rule over the whole run in time order (the steady rule carries state), then per pass
    delta_of = {k: with_rule(opened.scored, model, k).set_index("frame")["delta"] for k in kinds}
    reports = []
    for p in opened.chosen_passes():
        frames = p.frames
        for k in kinds:
            frames[f"delta_{k}"] = delta_of[k].loc[frames["frame"]].to_numpy()
        smoothed = None
        if smooth_tau is not None:
            frames["delta_smooth"] = causal_smooth(
                frames["delta"].to_numpy(), frames["t_s"].to_numpy(), smooth_tau
            )
            smoothed = pass_metrics(frames, frames["delta_smooth"].to_numpy())
        reports.append(
            PassReport(
                row_id=p.row_id,
                index=p.index,
                frames=frames,
                flag_source=p.flag_source,
                metrics=pass_metrics(frames, frames["delta"].to_numpy()),
                smoothed=smoothed,
                smooth_tau=smooth_tau,
                rule_upper=model.rule.upper_of(kind),
                shifted_end_times=_shifted_end_times(frames, field.row(p.row_id).length, shift),
                by_rule={k: pass_metrics(frames, frames[f"delta_{k}"].to_numpy()) for k in kinds},
            )
        )
    with atomic_output_dir(out_dir, force=force, manifest="report.json", kind="report") as staging:
        report = _report(
            run,
            model,
            field,
            reports,
            shift=shift,
            smooth_tau=smooth_tau,
            kind=kind,
            notes=opened.warnings,
        )
        from agrilog.evaluation.figures import write_html, write_map, write_timeline

        write_timeline(staging / "timeline.png", reports, f"run {run.path.name}")
        write_map(staging / "map.png", reports, field, run.projection.epsg)
        pd.concat(
            [r.frames.assign(row_id=r.row_id, pass_index=r.index) for r in reports],
            ignore_index=True,
        ).to_parquet(staging / "passes.parquet", index=False)
        write_manifest(staging / "report.json", report, "report")
        write_html(
            staging / "report.html",
            report,
            {"timeline": staging / "timeline.png", "map": staging / "map.png"},
        )
    return EvaluateResult(out_dir, report, reports)


def _report(
    run: Run,
    model: Model,
    field: Field,
    reports: list[PassReport],
    *,
    shift: float,
    smooth_tau: float | None,
    kind: str,
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    passes = []
    for r in reports:
        f = r.frames
        entry: dict[str, Any] = {
            "row": r.row_id,
            "index": r.index,
            "start_ns": int(f["stamp_ns"].iloc[0]),
            "end_ns": int(f["stamp_ns"].iloc[-1]),
            "frames": len(f),
            "metrics": r.metrics.as_dict(),
            "rules": {k: m.as_dict() for k, m in (r.by_rule or {}).items()},
        }
        if r.smoothed is not None:
            entry["smoothed"] = r.smoothed.as_dict()
            entry["smooth_tau_s"] = smooth_tau
        passes.append(entry)
    return {
        **manifest_header("report", {"shift_m": shift, "smooth_tau_s": smooth_tau, "rule": kind}),
        "run": run.path.name,
        "flag_source": reports[0].flag_source if reports else "derived",
        "model": {
            "method": model.method,
            "validation_auc": model.rule.validation_auc,
            "rule": model.rule.as_dict(),
            "rule_used": kind,
        },
        "inputs": review_inputs(run, model.path, field),
        "passes": passes,
        "warnings": [*field.warnings, *notes],
        "files": ["report.html", "timeline.png", "map.png", "passes.parquet"],
    }
