"""The event list: each low-confidence episode in a row's core, placed, timed and explained."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from agrilog.evaluation.opening import ScoredRun
from agrilog.evaluation.passes import CORE, RowPass
from agrilog.geo.field import Row
from agrilog.labels.zones import along_row
from agrilog.progress import ProgressFn
from agrilog.review.causes import (
    FixLimits,
    Reference,
    cloud_stats,
    lane_usual_strips,
    likely_causes,
    read_clouds,
    reference_frames,
    usual_holes,
    usual_tilt,
)
from agrilog.review.events import CONFIDENT, Episode, Filled, pass_episodes
from agrilog.review.timeline import iso_utc
from agrilog.runs.lane import LANE_AHEAD_M


@dataclass(frozen=True)
class Event:
    """One episode of the event list (report.json's `events`)."""

    number: int
    run: str
    row: str
    pass_index: int  # 0, 1, ... over the same row in the same run, as in every other table
    start_ns: int
    end_ns: int
    start_utc: str
    end_utc: str
    start_run_s: float  # seconds since the run's first cloud
    end_run_s: float
    duration_s: float
    along_start_m: float  # distance along the row from its start point
    along_end_m: float  # at the frame that ends the episode, as end_ns: a gap without clouds spans
    frame: int  # the frame of the lowest delta
    x: float
    y: float
    lat: float
    lon: float
    min_delta: float | None  # None when no frame of the episode could be scored
    peak_score: float | None
    causes: list[str] = field(default_factory=list)
    evidence: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return asdict(self)


def _real(filled: Filled, e: Episode) -> np.ndarray:
    """Indices into the pass's frames of the real (scored) frames of an episode."""
    span = slice(e.first, e.last + 1)
    return filled.origin[span][~filled.filler[span]]


def _ends_ahead(p: RowPass, frames: pd.DataFrame, row: Row) -> np.ndarray | None:
    """Each frame's sensor distance to the row's far end (the way the robot drives the pass)."""
    inside = p.frames["along_m"].to_numpy()[p.frames["flag"].to_numpy(bool)]
    if inside.size < 2:
        return None
    along = along_row(frames["sensor_x"].to_numpy(float), frames["sensor_y"].to_numpy(float), row)
    return row.length - along if inside[-1] >= inside[0] else along


def _row_end_ahead(
    p: RowPass, filled: Filled, e: Episode, located: pd.DataFrame, row: Row
) -> float | None:
    """The sensor's distance to the row's far end as the episode ends (its last real frame).

    None where that is no reason for the episode: a confident frame of the core ended it, so
    with the end as near or nearer in view the model trusted the tracking again, and something
    else kept delta low. Only an episode that lasts until the robot leaves the core (or the
    series ends) can be the early warning of the row's end.
    """
    after = e.last + 1
    if after < filled.t_s.size and filled.eligible[after]:
        return None  # eligible and not in the episode: a real frame with delta >= 0.5
    ahead = _ends_ahead(p, located.iloc[[-1]], row)
    return None if ahead is None else float(ahead[0])


def _lane_inside_row(p: RowPass, frames: pd.DataFrame, row: Row, reach_m: float) -> pd.DataFrame:
    """The frames of the pass whose lane (`reach_m` ahead of the sensor) ends inside the row.

    Nearer the row's far end the lane statistic reads the headland's trees, fences and parked
    machines, which say nothing of the row.
    """
    ahead = _ends_ahead(p, frames, row) if len(frames) else None
    return frames if ahead is None else frames[ahead >= reach_m]


def find_events(
    scored_run: ScoredRun,
    timeline: pd.DataFrame,
    *,
    min_event_s: float,
    progress: ProgressFn | None = None,
) -> list[Event]:
    """Every low episode in the in-row core of the first model's delta, with likely causes.

    Every number is 0: the caller numbers the report's events (`numbered`).
    """
    run = scored_run.run
    start_ns = int(run.frames["stamp_ns"].min())
    all_frames = run.frames.sort_values("stamp_ns")
    stamps_all = all_frames["stamp_ns"].to_numpy(np.int64)
    found = []
    for p in scored_run.passes:
        filled, episodes = pass_episodes(p, min_duration_s=min_event_s)
        found += [(p, filled, e) for e in episodes]
    # The reference: confident frames of the run's in-row core.
    confident = timeline[(timeline["zone"] == CORE) & (timeline["delta"] >= CONFIDENT)]
    wanted = set(reference_frames(confident))
    for p, filled, e in found:
        wanted.update(int(v) for v in p.frames["frame"].to_numpy()[_real(filled, e)])
    clouds = read_clouds(run, wanted) if found else {}
    hough = scored_run.models[0].hough
    reference = Reference.of(
        [cloud_stats(clouds[f], hough) for f in reference_frames(confident) if f in clouds]
    )
    limits = FixLimits.of(run)
    confident_frames = all_frames[all_frames["frame"].isin(confident["frame"])]
    lane = run.manifest.get("health", {}).get("lane", {})
    lane_reach = float(lane.get("ahead_m", LANE_AHEAD_M)[1])
    # The lane is read, for the usual strips and for each episode, where it stays in the row.
    sees_headland: set[int] = set()
    for p in scored_run.passes:
        inside = _lane_inside_row(p, p.frames, scored_run.field.row(p.row_id), lane_reach)
        sees_headland.update(set(p.frames["frame"]) - set(inside["frame"]))
    lane_usual = lane_usual_strips(confident_frames[~confident_frames["frame"].isin(sees_headland)])
    holes_usual = usual_holes(confident_frames)
    tilt_usual = usual_tilt(confident_frames)
    events = []
    for k, (p, filled, e) in enumerate(found):
        f = p.frames
        first_ns, end_ns = filled.span_ns(e, f["stamp_ns"].to_numpy(np.int64))
        part = f.iloc[_real(filled, e)]
        at = f.iloc[int(filled.origin[e.first])] if part.empty else None
        window = all_frames.iloc[
            np.searchsorted(stamps_all, first_ns) : np.searchsorted(stamps_all, end_ns)
        ]
        stats = [cloud_stats(clouds[int(v)], hough) for v in part["frame"] if int(v) in clouds]
        delta = part["delta"].to_numpy(float)
        score = part["score"].to_numpy(float)
        if at is None:
            at = part.iloc[int(np.nanargmin(delta)) if np.isfinite(delta).any() else 0]
        located = part if not part.empty else f.iloc[[int(filled.origin[e.first])]]
        # The episode ends at the next frame (its time span does too): a gap reaches across.
        after = e.last + 1
        ends_at = (
            f.iloc[[int(filled.origin[after])]]
            if after < filled.t_s.size and not filled.filler[after]
            else located.iloc[[-1]]
        )
        row = scored_run.field.row(p.row_id)
        causes, evidence = likely_causes(
            window,
            stats,
            reference,
            limits,
            end_ahead_m=_row_end_ahead(p, filled, e, located, row),
            reach_m=float(hough.x_range[1]),
            lane_usual=lane_usual,
            lane_frames=window[(window["status"] == "kept") & ~window["frame"].isin(sees_headland)],
            holes_usual=holes_usual,
            tilt_usual=tilt_usual,
        )
        lon, lat = run.projection.to_lonlat(np.array([at["x"]]), np.array([at["y"]]))
        events.append(
            Event(
                number=0,
                run=run.path.name,
                row=p.row_id,
                pass_index=p.index,
                start_ns=first_ns,
                end_ns=end_ns,
                start_utc=iso_utc(first_ns),
                end_utc=iso_utc(end_ns),
                start_run_s=(first_ns - start_ns) / 1e9,
                end_run_s=(end_ns - start_ns) / 1e9,
                duration_s=(end_ns - first_ns) / 1e9,
                along_start_m=float(located["along_m"].iloc[0]),
                along_end_m=float(ends_at["along_m"].iloc[0]),
                frame=int(at["frame"]),
                x=float(at["x"]),
                y=float(at["y"]),
                lat=float(lat[0]),
                lon=float(lon[0]),
                min_delta=float(np.nanmin(delta)) if np.isfinite(delta).any() else None,
                peak_score=float(np.nanmax(score)) if np.isfinite(score).any() else None,
                causes=causes,
                evidence=evidence,
            )
        )
        if progress is not None:
            progress(k + 1, len(found))
    return events


def numbered(events: list[Event]) -> list[Event]:
    """The events of one report (one run or many) in time order, numbered from 1.

    `find_events` leaves every number 0: a number is the event's place among all the events
    of the report, which one run alone cannot know.
    """
    ordered = sorted(events, key=lambda e: (e.start_ns, e.run))
    return [replace(e, number=k + 1) for k, e in enumerate(ordered)]


# Each column's type, so that a run without events writes the same schema as one with them
# (a null-typed column stops pandas and pyarrow reading two runs' tables as one).
_COLUMN_TYPES = {"int": "int64", "str": "str", "float": "float64", "float | None": "float64"}


def events_frame(events: list[Event]) -> pd.DataFrame:
    """The event list as a table (events.parquet / events.csv); evidence as a JSON string."""
    columns = [f for f in Event.__dataclass_fields__ if f not in ("causes", "evidence")]
    rows = [
        {
            **{c: getattr(e, c) for c in columns},
            "causes": "; ".join(e.causes),
            "evidence": json.dumps(e.evidence),
        }
        for e in events
    ]
    out = pd.DataFrame(rows, columns=[*columns, "causes", "evidence"])
    types = {c: _COLUMN_TYPES[Event.__dataclass_fields__[c].type] for c in columns}
    return out.astype({**types, "causes": "str", "evidence": "str"})
