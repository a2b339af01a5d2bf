"""`agrilog export`: a run and its confidence as an MCAP log for Foxglove, and a PlotJuggler table.

The MCAP (ROS 2 types, CDR) holds, at each cloud's stamp:

- `/agrilog/points` sensor_msgs/PointCloud2 in `lidar` (the region-of-interest points ingest
  kept, sensor origin and base_link axes),
- `/tf` map -> base_link from the RTK pose (map is the run's CRS shifted to its first pose, so
  float32 viewers keep centimetres), `/tf_static` base_link -> lidar, `/agrilog/pose`
  geometry_msgs/PoseStamped in map,
- `/agrilog/fix` sensor_msgs/NavSatFix of base_link in WGS84 (pyproj from the run's CRS), the
  track Foxglove's Map panel draws,
- `/agrilog/delta` and `/agrilog/score` std_msgs/Float64, `/agrilog/in_row_flag`
  std_msgs/Bool where the log had one, and with a field `/agrilog/label` std_msgs/String
  (normal, transition, anomalous), `/agrilog/label_code` Float64 (1, 0.5, 0) to plot and
  `/agrilog/rows` visualization_msgs/MarkerArray (each row a line strip in map, with its id),
- `/agrilog/events` std_msgs/String at the start of each low-delta episode (delta < 0.5 for at
  least `min_event_s`) in a row's core (with a field the in-row core of `agrilog review`'s
  passes, so an event is the same here and in its report; without one, where the in-row flag
  is up, else anywhere: row ends and headlands too, which a warning says), also an
  `agrilog.event` MCAP metadata record each,
- the metadata record `agrilog.map`: the CRS, and the origin of map in it and in WGS84, and
  `agrilog.scoring`: the model (its path and model.json's sha256) and the rule behind delta.

Foxglove's 3D panel then shows the cloud on the robot's path, and a plot panel delta beside it.
The timeline parquet has one row per frame, numbers first (t in seconds from the start), then
the stamp as a UTC timestamp (`time_utc`, which PlotJuggler and pandas take as clock time) and
as ISO-8601 text (`time_iso`, for tools whose numbers are doubles and lose nanoseconds).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from pyproj import Transformer

from agrilog.errors import ConfigError
from agrilog.evaluation.opening import every_pass, open_scored_run
from agrilog.geo.field import Field
from agrilog.labels.label import label_frames
from agrilog.labels.zones import ANOMALOUS, NORMAL, TRANSITION
from agrilog.logs.messages import (
    BOOL_TYPE,
    CLOUD_TYPE,
    FIX_TYPE,
    TF_TYPE,
    MessageFactory,
    point_dtype,
)
from agrilog.logs.writer import open_log_writer
from agrilog.manifest import (
    atomic_output_file,
    check_output_file,
    marked_schema,
    parquet_marked,
)
from agrilog.model.score import scored_by
from agrilog.progress import ProgressFn
from agrilog.review.events import pass_episodes

FLOAT_TYPE, STRING_TYPE, POSE_TYPE, MARKERS_TYPE = (
    "std_msgs/msg/Float64",
    "std_msgs/msg/String",
    "geometry_msgs/msg/PoseStamped",
    "visualization_msgs/msg/MarkerArray",
)
LOW_DELTA = 0.5
ROW_RGBA = (0.1, 0.6, 0.2, 1.0)
LABEL_CODES = {NORMAL: 1.0, TRANSITION: 0.5, ANOMALOUS: 0.0}
TOPICS = {
    "/tf_static": TF_TYPE,
    "/tf": TF_TYPE,
    "/agrilog/points": CLOUD_TYPE,
    "/agrilog/pose": POSE_TYPE,
    "/agrilog/fix": FIX_TYPE,
    "/agrilog/delta": FLOAT_TYPE,
    "/agrilog/score": FLOAT_TYPE,
    "/agrilog/in_row_flag": BOOL_TYPE,
    "/agrilog/label": STRING_TYPE,
    "/agrilog/label_code": FLOAT_TYPE,
    "/agrilog/rows": MARKERS_TYPE,
    "/agrilog/events": STRING_TYPE,
}
FIELD_TOPICS = ("/agrilog/label", "/agrilog/label_code", "/agrilog/rows")


@dataclass(frozen=True)
class Episode:
    """A stretch of frames in a row where delta stayed low: the LiDAR tracking was not trusted."""

    start_ns: int  # the first low frame
    end_ns: int  # the frame that ended it (delta back up, or the row left), or the last frame
    min_delta: float
    first_frame: int  # index into the series
    frames: int

    @property
    def duration_s(self) -> float:
        """From the first low frame to the frame that ended the episode."""
        return (self.end_ns - self.start_ns) / 1e9


def event_text(number: int, episode: Episode) -> str:
    """The /agrilog/events message: how long delta stayed low, or that no cloud came at all."""
    what = (
        f"delta < {LOW_DELTA} for {episode.duration_s:.1f} s (min {episode.min_delta:.2f})"
        if np.isfinite(episode.min_delta)
        else f"no cloud for {episode.duration_s:.1f} s (no tracking)"
    )
    return f"event {number}: {what} from {iso_utc(episode.start_ns)}"


def low_delta_episodes(
    stamp_ns: np.ndarray,
    delta: np.ndarray,
    in_row: np.ndarray,
    *,
    threshold: float = LOW_DELTA,
    min_s: float = 0.5,
) -> list[Episode]:
    """Every run of in-row frames with delta < threshold that lasts at least `min_s`."""
    low = (np.asarray(delta) < threshold) & np.asarray(in_row, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], low.astype(np.int8), [0]])))
    episodes = []
    for first, stop in zip(edges[::2], edges[1::2], strict=True):
        end = stamp_ns[stop] if stop < len(stamp_ns) else stamp_ns[stop - 1]
        episode = Episode(
            int(stamp_ns[first]),
            int(end),
            float(np.min(delta[first:stop])),
            int(first),
            int(stop - first),
        )
        if episode.duration_s >= min_s:
            episodes.append(episode)
    return episodes


def iso_utc(stamp_ns: int | np.ndarray | pd.Series) -> pd.Series | str:
    """Nanosecond stamps as ISO-8601 UTC text with all nine digits (2026-06-15T10:02:03.123456789Z)."""
    stamps = pd.to_datetime(pd.Series(np.atleast_1d(stamp_ns)).astype(np.int64), utc=True)
    text = stamps.dt.strftime("%Y-%m-%dT%H:%M:%S.") + (stamps.astype(np.int64) % 10**9).map(
        "{:09d}Z".format
    )
    return text.iloc[0] if np.ndim(stamp_ns) == 0 else text


@dataclass(frozen=True)
class ReviewLog:
    """What `export_review` wrote."""

    mcap: Path
    timeline: Path
    frames: int
    topics: tuple[str, ...]
    warnings: tuple[str, ...] = ()  # a label mismatch that was allowed; no field given


REVIEW_LOG = "an MCAP written by `agrilog export`"
TIMELINE = "a timeline written by `agrilog export`"
TIMELINE_KIND = b"review-timeline"  # its mark (manifest.OUTPUT_MARK)
MAP_METADATA = "agrilog.map"  # the metadata record that every export holds, and no log


def is_review_log(path: Path) -> bool:
    """Whether `path` is an MCAP `agrilog export` wrote: it holds the map metadata record."""
    try:
        with path.open("rb") as stream:
            return any(m.name == MAP_METADATA for m in make_reader(stream).iter_metadata())
    except Exception:  # not an MCAP, or a damaged one: not ours either
        return False


def is_review_timeline(path: Path) -> bool:
    """Whether `path` is the parquet timeline beside an export."""
    return parquet_marked(path, TIMELINE_KIND)


def export_review(
    run_path: Path,
    model_path: Path,
    out: Path,
    *,
    field_path: Path | None = None,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    min_event_s: float = 0.5,
    rule: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> ReviewLog:
    """Score the run and write `out` (MCAP) and its timeline (`out` with .parquet) atomically.

    With a field, the frames are labelled with the model's label config (the dataset's, carried
    in model.json), `shift` None keeping its shift (evaluation.opening). `rule` names the
    decision rule of delta (None: the model's default).
    """
    out = Path(out)
    if out.suffix.lower() != ".mcap":  # Foxglove opens an MCAP by its extension
        raise ConfigError(f"--out {out}: expected an .mcap file name")
    timeline_path = out.with_suffix(".parquet")
    # --force replaces an earlier export (both files), never a log or a run's own table.
    check_output_file(out, (".mcap",), force=force, ours=(REVIEW_LOG, is_review_log))
    check_output_file(
        timeline_path, (".parquet",), force=force, ours=(TIMELINE, is_review_timeline)
    )
    opened = open_scored_run(
        run_path,
        [model_path],
        field_path,
        shift=shift,
        allow_label_mismatch=allow_label_mismatch,
        find_passes=False,
        rule=rule,
        what="export",
        progress=progress,
    )
    run, field, scored = opened.run, opened.field, opened.scored
    labels = None
    if field is not None:
        labelled = label_frames(run, field, opened.labels)
        labels = dict(zip(labelled["frame"], labelled["label"], strict=True))
    scored = scored.sort_values("stamp_ns").reset_index(drop=True)
    origin = scored[["x", "y"]].iloc[0].to_numpy() if len(scored) else np.zeros(2)
    z0 = float(run.kept["z"].iloc[0]) if len(run.kept) else 0.0
    z = run.kept.set_index("frame")["z"]
    lever = tuple(float(v) for v in run.manifest["mounts"]["lidar"]["translation"])

    to_wgs84 = Transformer.from_crs(run.projection.epsg, 4326, always_xy=True)
    lon, lat = to_wgs84.transform(scored["x"].to_numpy(), scored["y"].to_numpy())
    scored = scored.assign(lat=lat, lon=lon)
    fix_of = run.kept.set_index("frame")[["fix_status", "fix_sigma_m"]]
    episodes = (
        low_delta_episodes(
            scored["stamp_ns"].to_numpy(),
            scored["delta"].to_numpy(),
            _in_row(scored),
            min_s=min_event_s,
        )
        if field is None
        else core_episodes(scored, field, opened.shift, min_s=min_event_s)
    )

    factory = MessageFactory.for_ros(2)
    topics = [t for t in TOPICS if labels is not None or t not in FIELD_TOPICS]
    if not scored["in_row_flag"].notna().any():
        topics.remove("/agrilog/in_row_flag")
    if not episodes:
        topics.remove("/agrilog/events")
    by_frame = scored.set_index("frame")
    with atomic_output_file(out) as staging:
        writer = open_log_writer(staging, "mcap", factory)
        try:
            for topic in topics:
                writer.add_topic(topic, TOPICS[topic])
            t0 = int(scored["stamp_ns"].iloc[0]) if len(scored) else 0
            static = factory.tf_static(t0, [("base_link", "lidar", lever, 0.0)])
            writer.write("/tf_static", t0, factory.serialize(static, TF_TYPE))
            (lon0,), (lat0,) = to_wgs84.transform([origin[0]], [origin[1]])
            writer.add_metadata(
                MAP_METADATA,
                {
                    "frame_id": "map",
                    "crs": f"EPSG:{run.projection.epsg}",
                    "origin_x": repr(float(origin[0])),
                    "origin_y": repr(float(origin[1])),
                    "origin_z": repr(z0),
                    "origin_lat": repr(float(lat0)),
                    "origin_lon": repr(float(lon0)),
                    "meaning": "map = the run's CRS shifted by (origin_x, origin_y, origin_z)",
                },
            )
            writer.add_metadata("agrilog.scoring", scored_by(opened.models[0], rule))
            if field is not None:
                strips = [
                    (r.row_id, _in_map(np.asarray(r.line.coords), origin)) for r in field.rows
                ]
                rows = factory.line_strips(t0, "map", strips, width_m=0.15, rgba=ROW_RGBA)
                writer.write("/agrilog/rows", t0, factory.serialize(rows, MARKERS_TYPE))
            event_messages: list[tuple[int, bytes]] = []
            for number, episode in enumerate(episodes, 1):
                first = scored.iloc[episode.first_frame]
                event = {
                    "index": str(number),
                    "start_ns": str(episode.start_ns),
                    "end_ns": str(episode.end_ns),
                    "start_utc": iso_utc(episode.start_ns),
                    "end_utc": iso_utc(episode.end_ns),
                    "duration_s": f"{episode.duration_s:.3f}",
                    "min_delta": f"{episode.min_delta:.4f}",
                    "frames": str(episode.frames),
                    "lat": f"{first['lat']:.8f}",
                    "lon": f"{first['lon']:.8f}",
                }
                writer.add_metadata("agrilog.event", event)
                text = event_text(number, episode)
                event_messages.append(
                    (episode.start_ns, factory.serialize(factory.string(text), STRING_TYPE))
                )
            # Each event goes in among the frames at its time, so the file runs in time order
            # and its first chunk does not span the whole run.
            event_messages.sort(key=lambda m: m[0])
            for frame, points in run.iter_clouds():
                if frame not in by_frame.index:
                    continue
                row = by_frame.loc[frame]
                stamp = int(row["stamp_ns"])
                while event_messages and event_messages[0][0] <= stamp:
                    writer.write("/agrilog/events", *event_messages.pop(0))
                xyz = (
                    float(row["x"] - origin[0]),
                    float(row["y"] - origin[1]),
                    float(z[frame] - z0),
                )
                messages = [
                    (
                        "/tf",
                        factory.tf_static(stamp, [("map", "base_link", xyz, float(row["yaw"]))]),
                    ),
                    ("/agrilog/points", _cloud(factory, stamp, points)),
                    ("/agrilog/pose", factory.pose(stamp, "map", xyz, float(row["yaw"]))),
                    ("/agrilog/fix", _fix(factory, stamp, row, z[frame], fix_of.loc[frame])),
                    ("/agrilog/delta", factory.float64(row["delta"])),
                    ("/agrilog/score", factory.float64(row["score"])),
                ]
                if "/agrilog/in_row_flag" in topics and pd.notna(row["in_row_flag"]):
                    messages.append(
                        ("/agrilog/in_row_flag", factory.flag(bool(row["in_row_flag"])))
                    )
                if labels is not None:
                    label = labels[frame]
                    messages.append(("/agrilog/label", factory.string(label)))
                    messages.append(("/agrilog/label_code", factory.float64(LABEL_CODES[label])))
                for topic, message in messages:
                    writer.write(topic, stamp, factory.serialize(message, TOPICS[topic]))
            for stamp, message in event_messages:  # events after the last frame written
                writer.write("/agrilog/events", stamp, message)
        finally:
            writer.close()
        with atomic_output_file(timeline_path) as table:
            timeline = pa.Table.from_pandas(_timeline(scored, labels), preserve_index=False)
            pq.write_table(timeline.cast(marked_schema(timeline.schema, TIMELINE_KIND)), table)
    warnings = opened.warnings if field is not None else (*opened.warnings, _fieldless(scored))
    return ReviewLog(out, timeline_path, len(scored), tuple(topics), warnings)


def _fieldless(scored: pd.DataFrame) -> str:
    """The line an export without a field gives: its events are not the ones review finds.

    Without the rows their ends are unknown, so a stretch of low delta as the robot leaves a
    row (or, without an in-row flag, in a headland) is an event here and none in the report.
    """
    where = (
        "while the log's in-row flag is up, row ends included"
        if scored["in_row_flag"].notna().any()
        else "row ends and headlands included"
    )
    return (
        f"without --field the events are every low-confidence stretch ({where}), not the "
        "in-row events of `agrilog review`, which looks in each row's core only; give --field "
        "for the same events"
    )


def _in_row(scored: pd.DataFrame) -> np.ndarray:
    """Where a low delta is an event without a field: the log's in-row flag, else every frame."""
    if scored["in_row_flag"].notna().any():
        return scored["in_row_flag"].fillna(False).to_numpy(bool)
    return np.ones(len(scored), bool)


def core_episodes(
    scored: pd.DataFrame, field: Field, shift: float, *, min_s: float
) -> list[Episode]:
    """The events `agrilog review` finds: low delta in each pass's in-row core, or no cloud.

    The same passes, core and gaps (`agrilog.review.events`), so an event has one start and
    one length in the report and here. An episode that begins in a gap starts at the frame
    before it; its lowest delta is NaN when no frame of it was scored.
    """
    index_of = {int(f): k for k, f in enumerate(scored["frame"])}
    found = []
    for p in every_pass(scored, field, shift=shift):
        f = p.frames
        filled, episodes = pass_episodes(p, min_duration_s=min_s)
        frames = f["frame"].to_numpy()
        for e in episodes:
            span = slice(e.first, e.last + 1)
            real = ~filled.filler[span]
            lows = filled.delta[span][real]
            start_ns, end_ns = filled.span_ns(e, f["stamp_ns"].to_numpy(np.int64))
            found.append(
                Episode(
                    start_ns,
                    end_ns,
                    float(lows.min()) if lows.size else float("nan"),
                    index_of[int(frames[filled.origin[e.first]])],
                    int(real.sum()),
                )
            )
    return sorted(found, key=lambda e: e.start_ns)


def _in_map(coords: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Projected (x, y) points in map, on the ground plane (z 0)."""
    xy = coords[:, :2] - origin
    return np.column_stack([xy, np.zeros(len(xy))])


def _fix(factory: MessageFactory, stamp_ns: int, row: pd.Series, z: float, fix: pd.Series):
    """base_link's position as a NavSatFix with the status of the fix it came from.

    The covariance is left unknown: the run keeps the horizontal sigma only, not the vertical.
    """
    status = int(fix["fix_status"]) if pd.notna(fix["fix_status"]) else -1
    return factory.fix(
        stamp_ns,
        "base_link",
        float(row["lat"]),
        float(row["lon"]),
        float(z),
        status=status,
        sigma_h=None,
        sigma_v=None,
    )


def _cloud(factory: MessageFactory, stamp_ns: int, points: np.ndarray):
    pts = np.zeros(len(points), point_dtype("compact"))
    for k, name in enumerate(("x", "y", "z", "intensity")):
        pts[name] = points[:, k]
    return factory.cloud(stamp_ns, "lidar", pts, 1, len(pts))


def _timeline(scored: pd.DataFrame, labels: dict[int, str] | None) -> pd.DataFrame:
    """Numbers, time first, then clock time: what a plotting tool takes without questions."""
    t0 = scored["stamp_ns"].iloc[0] if len(scored) else 0
    out = pd.DataFrame(
        {
            "t": (scored["stamp_ns"] - t0) / 1e9,
            "stamp_ns": scored["stamp_ns"].astype(np.int64),
            "frame": scored["frame"].astype(np.int64),
            "x": scored["x"],
            "y": scored["y"],
            "yaw": scored["yaw"],
            "score": scored["score"],
            "s": scored["s"],
            "delta": scored["delta"],
            "in_row_flag": scored["in_row_flag"]
            .astype("boolean")
            .astype("Float64")
            .to_numpy(dtype=float, na_value=np.nan),
        }
    )
    if labels is not None:
        out["label_code"] = [LABEL_CODES[labels[f]] for f in scored["frame"]]
    out["time_utc"] = pd.to_datetime(out["stamp_ns"], utc=True)
    out["time_iso"] = iso_utc(out["stamp_ns"].to_numpy()).to_numpy() if len(out) else []
    return out
