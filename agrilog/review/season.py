"""`agrilog season`: many runs of one field, reviewed on the fleet layer, side by side.

Each run is reviewed in its own task (`fleet.run_tasks`: in-process, local processes or Dask),
which returns only its per-row table and events; the parent draws the rows x runs heatmap of
confident in-row time and writes season.html, season.json (schemas/season) and
season_events.parquet (every event of the season). A run that fails is named in the warnings
and the others go on.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from agrilog.errors import AgrilogError, ConfigError
from agrilog.evaluation.opening import open_scored_run
from agrilog.fleet import Outcome, expand_runs, run_tasks
from agrilog.manifest import atomic_output_dir, check_output_dir, manifest_header, write_manifest
from agrilog.progress import ProgressFn
from agrilog.reports.html import STYLE, embed_image
from agrilog.review.eventlist import Event, events_frame, find_events, numbered
from agrilog.review.events import MIN_EVENT_S
from agrilog.review.map import PALETTE
from agrilog.review.page import embedded_json, html_table
from agrilog.review.summary import SeasonSummary
from agrilog.review.tables import pass_entry, row_table
from agrilog.review.timeline import frame_timeline

WORSE_BY = 0.10
"""A row got worse when its latest confident share is this much below its earlier median."""


@dataclass(frozen=True)
class SeasonJob:
    """One run of the season to review (picklable: paths and numbers only)."""

    run: Path
    model: Path
    field: Path
    shift: float | None  # None: the model's own
    allow_label_mismatch: bool
    min_event_s: float
    rule: str | None = None  # None: the model's own


def review_one(job: SeasonJob) -> dict[str, Any]:
    """A run's rows and events: what the season needs, small enough to travel back."""
    scored = open_scored_run(
        job.run,
        [job.model],
        job.field,
        shift=job.shift,
        allow_label_mismatch=job.allow_label_mismatch,
        rule=job.rule,
    )
    events = find_events(scored, frame_timeline(scored), min_event_s=job.min_event_s)
    name = scored.run.path.name
    coverage = [pass_entry(name, scored.field, p, events) for p in scored.passes]
    return {
        "run": name,
        "path": str(scored.run.path),
        "start_ns": int(scored.run.frames["stamp_ns"].min()),
        "shift_m": scored.shift,
        "rule": scored.models[0].rule.kind_of(job.rule),
        "warnings": list(scored.warnings),
        "rows": row_table(scored.field, coverage, events),
        "events": [e.as_dict() for e in events],
    }


@dataclass(frozen=True)
class SeasonResult:
    """What `season` wrote, and the runs that failed."""

    out_dir: Path
    report: dict[str, Any]
    outcomes: list[Outcome]

    @property
    def summary(self) -> SeasonSummary:
        """The season's typed summary, what the CLI reports."""
        failed = tuple(f"{o.name}: {o.error}" for o in self.outcomes if not o.ok)
        return SeasonSummary.from_report(self.out_dir, self.report, failed)


def worse_rows(shares: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows whose latest share fell more than `WORSE_BY` below their median over earlier runs."""
    out = []
    for row, values in shares.iterrows():
        known = values.dropna()
        if len(known) < 2:
            continue
        before, latest = float(np.median(known.iloc[:-1])), float(known.iloc[-1])
        if latest < before - WORSE_BY:
            out.append(
                {"row": str(row), "before": before, "latest": latest, "run": str(known.index[-1])}
            )
    return out


def _heatmap(path: Path, shares: pd.DataFrame, labels: list[str]) -> None:
    fig = Figure(
        figsize=(max(5, 1.1 * shares.shape[1] + 2.5), max(3, 0.35 * shares.shape[0] + 1.8)),
        layout="constrained",
    )
    ax = fig.subplots()
    image = ax.imshow(shares.to_numpy(float), cmap=PALETTE, norm=Normalize(0, 1), aspect="auto")
    ax.set_yticks(range(shares.shape[0]), shares.index)
    ax.set_xticks(range(shares.shape[1]), labels, rotation=30, ha="right")
    for (i, j), value in np.ndenumerate(shares.to_numpy(float)):
        text = "–" if np.isnan(value) else f"{value:.0%}"
        ax.text(
            j,
            i,
            text,
            ha="center",
            va="center",
            fontsize=10,
            color="white" if not value > 0.6 else "black",
        )
    # Two short lines: one long label ran off a small figure's edge.
    fig.colorbar(image, ax=ax, label="share of in-row core time\nwith delta ≥ 0.5")
    ax.set_xlabel("run (UTC start)")
    ax.set_ylabel("row")
    fig.savefig(path, dpi=100)


def season(
    inputs: Sequence[str | Path],
    model_path: Path,
    field_path: Path,
    out_dir: Path,
    *,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    min_event_s: float = MIN_EVENT_S,
    rule: str | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> SeasonResult:
    """Review every run, then write the season's page, table and heatmap.

    `rule` names the decision rule of delta (None: the model's default).
    """
    runs = expand_runs(inputs)
    if not runs:
        raise ConfigError("no run found in the inputs")
    check_output_dir(out_dir, force=force, manifest="season.json")
    jobs = [
        SeasonJob(
            Path(r).resolve(),
            Path(model_path).resolve(),
            Path(field_path).resolve(),
            shift,
            allow_label_mismatch,
            min_event_s,
            rule,
        )
        for r in runs
    ]
    outcomes = run_tasks(
        review_one,
        jobs,
        [str(r) for r in runs],
        workers=workers,
        scheduler=scheduler,
        progress=progress,
    )
    done = sorted((o.value for o in outcomes if o.ok), key=lambda v: (v["start_ns"], v["run"]))
    if not done:
        errors = {o.error for o in outcomes}
        if len(errors) == 1 and len(outcomes) > 1:  # a bad field or model: said once
            raise AgrilogError(
                f"no run of the season could be reviewed, all {len(outcomes)} for one reason: "
                + errors.pop()
            )
        raise AgrilogError(
            "no run of the season could be reviewed: "
            + "; ".join(f"{o.name}: {o.error}" for o in outcomes)
        )
    names = [v["run"] for v in done]
    if len(set(names)) < len(names):
        raise ConfigError("two runs of the season share a directory name; rename one")
    row_ids = [r["row"] for r in done[0]["rows"]]
    shares = pd.DataFrame(
        {v["run"]: [r["confident_share"] for r in v["rows"]] for v in done}, index=row_ids
    ).astype(float)
    counts = pd.DataFrame({v["run"]: [r["events"] for r in v["rows"]] for v in done}, index=row_ids)
    labels = [f"{v['run']}\n{pd.Timestamp(v['start_ns'], tz='UTC'):%Y-%m-%d %H:%M}" for v in done]
    events = numbered([Event(**e) for v in done for e in v["events"]])
    table = events_frame(events)
    report = {
        **manifest_header(
            "season",
            {
                "shift_m": done[0]["shift_m"],
                "rule": done[0]["rule"],
                "min_event_s": min_event_s,
                "worse_by": WORSE_BY,
            },
        ),
        "model": str(model_path),
        "field": str(field_path),
        "runs": [
            {
                "run": v["run"],
                "path": v["path"],
                "start_ns": v["start_ns"],
                "events": len(v["events"]),
            }
            for v in done
        ],
        "rows": [
            {
                "row": row,
                "confident_share": [None if np.isnan(x) else float(x) for x in shares.loc[row]],
                "events": [int(x) for x in counts.loc[row]],
                "events_total": int(counts.loc[row].sum()),
            }
            for row in row_ids
        ],
        "worse": worse_rows(shares),
        "events": len(events),
        "warnings": [f"{o.name}: {o.error}" for o in outcomes if not o.ok]
        + list(dict.fromkeys(w for v in done for w in v["warnings"])),
        "files": ["season.html", "season.json", "season_events.parquet", "heatmap.png"],
    }
    with atomic_output_dir(out_dir, force=force, manifest="season.json") as staging:
        _heatmap(staging / "heatmap.png", shares, labels)
        table.to_parquet(staging / "season_events.parquet", index=False)
        write_manifest(staging / "season.json", report, "season")
        _page(staging / "season.html", report, staging / "heatmap.png", names)
    return SeasonResult(Path(out_dir), report, outcomes)


def _page(path: Path, report: dict[str, Any], heatmap: Path, names: list[str]) -> None:
    rows = html_table(
        "season-rows",
        ["row", *names, "events"],
        [
            [html.escape(r["row"])] + [f"{e}" for e in r["events"]] + [str(r["events_total"])]
            for r in report["rows"]
        ],
    )
    worse = (
        html_table(
            "worse",
            ["row", "earlier median", "latest", "in run"],
            [
                [
                    html.escape(w["row"]),
                    f"{w['before']:.0%}",
                    f"{w['latest']:.0%}",
                    html.escape(w["run"]),
                ]
                for w in report["worse"]
            ],
        )
        if report["worse"]
        else "<p id='worse'>No row got worse.</p>"
    )
    warnings = "".join(f"<li>{html.escape(w)}</li>" for w in report["warnings"])
    document = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>agrilog season</title><style>
{STYLE}
</style></head><body>
<h1>Season: which rows keep causing trouble?</h1>
<p>{len(report["runs"])} runs of field <b>{html.escape(report["field"])}</b>, model <b>{html.escape(report["model"])}</b>; {report["events"]} event(s) in all.</p>
<p>Each cell is the share of a row's in-row core time, in one run, where delta &ge; 0.5 (the LiDAR row
tracking could be trusted); a dash: the run did not drive the row. A row got worse when its latest
share is more than {report["config"]["worse_by"]:.0%} below its median over the earlier runs.</p>
<figure id="heatmap"><img src='{embed_image(heatmap)}' alt='rows by runs heatmap'></figure>
<h2>Rows that got worse</h2>{worse}
<h2>Events per row and run</h2>{rows}
{f"<h2>Warnings and runs that failed</h2><ul>{warnings}</ul>" if warnings else ""}
<script type="application/json" id="report-data">{embedded_json(report)}</script>
</body></html>
"""
    path.write_text(document, encoding="utf-8")
