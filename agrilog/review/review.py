"""`agrilog review`: every pass over every row of one or more runs, the events and their causes.

The report directory holds report.html (self-contained), report.json (schemas/review), the
per-frame timeline review.parquet, events.parquet, map.png, one timeline-<run>.png per run,
track.geojson and events.geojson (and review.gpkg with pyogrio), and with `csv` among the
formats events.csv and review.csv.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError
from agrilog.evaluation.opening import ScoredRun, open_scored_run
from agrilog.evaluation.passes import CORE, RowPass
from agrilog.hough.transform import hough_image
from agrilog.manifest import (
    atomic_output_dir,
    check_output_dir,
    manifest_header,
    sha256_of,
    write_manifest,
)
from agrilog.model.store import MODEL_MANIFEST
from agrilog.progress import ProgressFn
from agrilog.review import gis
from agrilog.review.causes import FixLimits, read_clouds
from agrilog.review.eventlist import Event, events_frame, find_events, numbered
from agrilog.review.events import CONFIDENT, MIN_EVENT_S, disagreements
from agrilog.review.map import field_origin, write_map
from agrilog.review.page import write_review_page
from agrilog.review.plots import cloud_thumbnail, fix_class, hough_thumbnail, timeline_figure
from agrilog.review.summary import ReviewSummary
from agrilog.review.tables import pass_entry, row_table
from agrilog.review.timeline import frame_timeline, iso_utc
from agrilog.runs.run import RUN_MANIFEST

log = logging.getLogger(__name__)

FORMATS = ("parquet", "csv")
MAX_THUMBNAILS = 200
"""Events beyond this many get no thumbnails (the page would grow past a few megabytes)."""


@dataclass(frozen=True)
class ReviewResult:
    """What `review` wrote, and what it found."""

    out_dir: Path
    report: dict[str, Any]
    events: list[Event]
    notes: list[str]  # e.g. an output skipped for a missing optional dependency

    @property
    def summary(self) -> ReviewSummary:
        """The review's typed summary, what the CLI reports."""
        return ReviewSummary.from_report(self.out_dir, self.report, tuple(self.notes))


def model_names(paths: Sequence[Path]) -> list[str]:
    """Each model's directory name, made distinct with its position when two share one."""
    names = [Path(p).name for p in paths]
    return [f"{n} ({k + 1})" if names.count(n) > 1 else n for k, n in enumerate(names)]


def _run_summary(scored: ScoredRun, limits: FixLimits) -> dict[str, Any]:
    run = scored.run
    frames = run.frames.sort_values("stamp_ns")
    stamps = frames["stamp_ns"].to_numpy(np.int64)
    kept = scored.scored
    steps = np.hypot(np.diff(kept["x"].to_numpy(float)), np.diff(kept["y"].to_numpy(float)))
    dt = np.diff(stamps, append=stamps[-1]) / 1e9
    classes = fix_class(frames, limits)
    return {
        "name": run.path.name,
        "path": str(run.path),
        "logs": [str(s["path"]) for s in run.manifest.get("sources", [])],
        "start_ns": int(stamps[0]),
        "end_ns": int(stamps[-1]),
        "start_utc": iso_utc(int(stamps[0])),
        "end_utc": iso_utc(int(stamps[-1])),
        "duration_s": float((stamps[-1] - stamps[0]) / 1e9),
        "distance_m": float(steps.sum()),
        "clouds": len(frames),
        "kept": int((frames["status"] == "kept").sum()),
        "dropped": {
            str(k): int(v)
            for k, v in frames.loc[frames["status"] != "kept", "reason"].value_counts().items()
        },
        "fix_quality_s": {
            c: float(dt[classes == c].sum()) for c in ("rtk_fixed", "rtk_float", "single", "none")
        },
    }


def _other_deltas(scored: ScoredRun) -> list[pd.Series]:
    """The delta of every model but the first, by frame."""
    return [other.set_index("frame")["delta"] for other in scored.scores[1:]]


def _on_pass(deltas: list[pd.Series], p: RowPass) -> list[np.ndarray]:
    """Those deltas on a pass's frames (NaN where a model has none)."""
    return [d.reindex(p.frames["frame"]).to_numpy(float) for d in deltas]


def _disagreements(
    scored: ScoredRun, others: list[pd.Series], min_event_s: float, names: list[str]
) -> tuple[list[dict[str, Any]], float, float]:
    """Episodes in the core where the first two models disagree; core time agreeing, total.

    `others`: `_other_deltas` of the run. Each episode names the model that trusted the
    tracking there (`names`: the models').
    """
    out, agree, total = [], 0.0, 0.0
    for p in scored.passes:
        f = p.frames
        other = _on_pass(others[:1], p)[0]
        core = (f["zone"] == CORE).to_numpy()
        t = f["t_s"].to_numpy()
        dt = np.diff(t, append=t[-1] + (np.median(np.diff(t)) if len(t) > 1 else 0.1))
        a = f["delta"].to_numpy(float) >= CONFIDENT
        b = other >= CONFIDENT
        agree += float(dt[core & (a == b)].sum())
        total += float(dt[core].sum())
        for e, trusted in disagreements(
            t, f["delta"].to_numpy(float), other, core, min_duration_s=min_event_s
        ):
            start_ns = int(f["stamp_ns"].iloc[e.first])
            out.append(
                {
                    "run": scored.run.path.name,
                    "row": p.row_id,
                    "pass": p.index + 1,
                    "start_ns": start_ns,
                    "start_utc": iso_utc(start_ns),
                    "duration_s": e.duration_s,
                    "along_start_m": float(f["along_m"].iloc[e.first]),
                    "trusted_by": names[0] if trusted == "a" else names[1],
                }
            )
    return out, agree, total


def _thumbnails(scored: dict[str, ScoredRun], events: list[Event]) -> dict[int, tuple[str, str]]:
    """Each event's Hough image and cloud, of its frame of lowest delta.

    An event without a cloud of its own (a dropout: its frame is the one before the silence)
    gets none: the cloud before it is not what the event was.
    """
    out = {}
    for name, s in scored.items():
        stamp = s.run.frames.set_index("frame")["stamp_ns"]
        mine = [
            e
            for e in events
            if e.run == name and e.number <= MAX_THUMBNAILS and stamp[e.frame] >= e.start_ns
        ]
        clouds = read_clouds(s.run, [e.frame for e in mine])
        for e in mine:
            points = clouds.get(e.frame)
            if points is not None:
                image = hough_image(points, s.models[0].hough)
                out[e.number] = (hough_thumbnail(image), cloud_thumbnail(points))
    return out


def review_runs(
    run_paths: Sequence[Path],
    model_paths: Sequence[Path],
    field_path: Path,
    out_dir: Path,
    *,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    min_event_s: float = MIN_EVENT_S,
    formats: Sequence[str] = ("parquet",),
    rule: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> ReviewResult:
    """Review every pass over every row of the runs; write the report directory atomically.

    `shift` None reviews at the models' own labelling shift (evaluation.opening). `rule` names the
    decision rule of every model (None: each model's own default).
    """
    if not run_paths:
        raise ConfigError("name at least one run")
    if min_event_s < 0:
        raise ConfigError(f"--min-event {min_event_s}: seconds must not be negative")
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise ConfigError(f"--format {', '.join(unknown)}: expected {' or '.join(FORMATS)}")
    check_output_dir(out_dir, force=force, manifest="report.json", kind="review")
    names = model_names(model_paths)
    scored: dict[str, ScoredRun] = {}
    timelines, events = [], []
    for path in run_paths:
        s = open_scored_run(
            path,
            model_paths,
            field_path,
            shift=shift,
            allow_label_mismatch=allow_label_mismatch,
            rule=rule,
            progress=progress,
        )
        if s.run.path.name in scored:
            raise ConfigError(f"{path}: two runs named {s.run.path.name}; rename one")
        scored[s.run.path.name] = s
        timelines.append((s, frame_timeline(s)))
        run_events = find_events(s, timelines[-1][1], min_event_s=min_event_s)
        log.info(
            "run %s: low-confidence events of %g s or more: %d", path, min_event_s, len(run_events)
        )
        events += run_events
    events = numbered(events)
    first = next(iter(scored.values()))
    field = first.field
    others = {name: _other_deltas(s) for name, s in scored.items()}
    coverage = [
        pass_entry(name, s.field, p, events, _on_pass(others[name], p))
        for name, s in scored.items()
        for p in s.passes
    ]
    report = _report(
        scored, names, field_path, coverage, events, shift=first.shift, min_event_s=min_event_s
    )
    if len(model_paths) > 1:
        found, agree, total = [], 0.0, 0.0
        for name, s in scored.items():
            part, a, t = _disagreements(s, others[name], min_event_s, names)
            found += part
            agree, total = agree + a, total + t
        report["disagreements"] = found
        report["agreement_share"] = agree / total if total > 0 else None
    notes = []
    timeline = pd.concat([t for _, t in timelines], ignore_index=True)
    with atomic_output_dir(out_dir, force=force, manifest="report.json", kind="review") as staging:
        map_info = write_map(
            staging / "map.png",
            timeline,
            field,
            events,
            title=f"{', '.join(scored)}: delta along the way",
        )
        report["field"]["labelled_rows"] = map_info["labelled_rows"]
        figures = {}
        for s, t in timelines:
            name = s.run.path.name
            figures[name] = staging / f"timeline-{name}.png"
            timeline_figure(
                t,
                s.run.frames.sort_values("stamp_ns"),
                [e for e in events if e.run == name],
                limits=FixLimits.of(s.run),
                model_names=names,
                title=f"run {name}",
            ).savefig(figures[name], dpi=90)
        timeline.to_parquet(staging / "review.parquet", index=False)
        table = events_frame(events)
        table.to_parquet(staging / "events.parquet", index=False)
        files = ["report.html", "report.json", "review.parquet", "events.parquet", "map.png"]
        files += [p.name for p in figures.values()]
        if "csv" in formats:
            table.to_csv(staging / "events.csv", index=False)
            timeline.to_csv(staging / "review.csv", index=False)
            files += ["events.csv", "review.csv"]
        track, points = gis.track_features(timeline), gis.event_features(events)
        gis.write_geojson(staging / "track.geojson", track, "track")
        gis.write_geojson(staging / "events.geojson", points, "events")
        files += ["track.geojson", "events.geojson"]
        skipped = gis.write_geopackage(staging / "review.gpkg", {"track": track, "events": points})
        if skipped is None:
            files.append("review.gpkg")
        else:
            notes.append(skipped)
        report["files"] = files
        write_manifest(staging / "report.json", report, "review")
        write_review_page(
            staging / "report.html",
            report,
            map_png=staging / "map.png",
            timelines=figures,
            thumbnails=_thumbnails(scored, events),
        )
    return ReviewResult(Path(out_dir), report, events, notes)


def _report(
    scored: dict[str, ScoredRun],
    names: list[str],
    field_path: Path,
    coverage: list[dict[str, Any]],
    events: list[Event],
    *,
    shift: float,
    min_event_s: float,
) -> dict[str, Any]:
    first = next(iter(scored.values()))
    field, projection = first.field, first.run.projection
    ox, oy = field_origin(field)
    lon, lat = projection.to_lonlat(np.array([ox]), np.array([oy]))
    inputs: dict[str, dict[str, str]] = {}
    for name, s in scored.items():
        inputs[f"run {name}"] = {
            "path": str(s.run.path),
            "sha256": sha256_of(s.run.path / RUN_MANIFEST),
        }
    for name, model in zip(names, first.models, strict=True):
        inputs[f"model {name}"] = {
            "path": str(model.path),
            "sha256": sha256_of(model.path / MODEL_MANIFEST),
        }
    inputs["field"] = {"path": str(field_path), "sha256": sha256_of(Path(field_path))}
    return {
        **manifest_header(
            "review", {"shift_m": shift, "min_event_s": min_event_s, "confident": CONFIDENT}
        ),
        "runs": [_run_summary(s, FixLimits.of(s.run)) for s in scored.values()],
        "models": [
            {
                "name": name,
                "path": str(model.path),
                "method": model.method,
                "validation_auc": model.rule.validation_auc,
            }
            for name, model in zip(names, first.models, strict=True)
        ],
        "field": {
            "name": Path(field_path).name,
            "rows": len(field.rows),
            "epsg": projection.epsg,
            "origin": {"x": ox, "y": oy, "lat": float(lat[0]), "lon": float(lon[0])},
        },
        "coverage": coverage,
        "rows": row_table(field, coverage, events, len(names)),
        "events": [e.as_dict() for e in events],
        "inputs": inputs,
        "warnings": sorted({w for s in scored.values() for w in (*s.field.warnings, *s.warnings)}),
    }
