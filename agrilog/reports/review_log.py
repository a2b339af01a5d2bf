"""`agrilog export`: a run and its confidence as an MCAP log for Foxglove, and a PlotJuggler table.

The MCAP (ROS 2 types, CDR) holds, at each cloud's stamp:

- `/agrilog/points` sensor_msgs/PointCloud2 in `lidar` (the region-of-interest points ingest
  kept, sensor origin and base_link axes),
- `/tf` map -> base_link from the RTK pose (map is the run's CRS shifted to its first pose, so
  float32 viewers keep centimetres), `/tf_static` base_link -> lidar, `/agrilog/pose`
  geometry_msgs/PoseStamped in map,
- `/agrilog/delta` and `/agrilog/score` std_msgs/Float64, `/agrilog/in_row_flag`
  std_msgs/Bool where the log had one, and with a field `/agrilog/label` std_msgs/String
  (normal, transition, anomalous) and `/agrilog/label_code` Float64 (1, 0.5, 0) to plot.

Foxglove's 3D panel then shows the cloud on the robot's path, and a plot panel delta beside it.
The timeline parquet has one row per frame and only numbers (t in seconds from the start first),
the shape PlotJuggler's parquet loader and any dataframe library take.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from agrilog.errors import OutputExistsError
from agrilog.geo.field import load_field
from agrilog.labels.label import LabelConfig, label_frames
from agrilog.labels.zones import ANOMALOUS, NORMAL, TRANSITION
from agrilog.manifest import atomic_output_file
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.runs.run import load_run
from agrilog.simulation.logwriter import open_log_writer
from agrilog.simulation.messages import BOOL_TYPE, CLOUD_TYPE, TF_TYPE, MessageFactory, point_dtype

ProgressFn = Callable[[int, int], None]
FLOAT_TYPE, STRING_TYPE, POSE_TYPE = (
    "std_msgs/msg/Float64",
    "std_msgs/msg/String",
    "geometry_msgs/msg/PoseStamped",
)
LABEL_CODES = {NORMAL: 1.0, TRANSITION: 0.5, ANOMALOUS: 0.0}
TOPICS = {
    "/tf_static": TF_TYPE,
    "/tf": TF_TYPE,
    "/agrilog/points": CLOUD_TYPE,
    "/agrilog/pose": POSE_TYPE,
    "/agrilog/delta": FLOAT_TYPE,
    "/agrilog/score": FLOAT_TYPE,
    "/agrilog/in_row_flag": BOOL_TYPE,
    "/agrilog/label": STRING_TYPE,
    "/agrilog/label_code": FLOAT_TYPE,
}


@dataclass(frozen=True)
class ReviewLog:
    """What `export_review` wrote."""

    mcap: Path
    timeline: Path
    frames: int
    topics: tuple[str, ...]


def export_review(
    run_path: Path,
    model_path: Path,
    out: Path,
    *,
    field_path: Path | None = None,
    shift: float = 5.0,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> ReviewLog:
    """Score the run and write `out` (MCAP) and its timeline (`out` with .parquet) atomically."""
    out = Path(out)
    timeline_path = out.with_suffix(".parquet")
    for target in (out, timeline_path):
        if target.exists() and not force:
            raise OutputExistsError(target)
    run = load_run(run_path)
    scored = score_run(run, load_model(model_path), progress)
    labels = None
    if field_path is not None:
        field = load_field(field_path, run.projection)
        labelled = label_frames(run, field, LabelConfig(shift_m=shift))
        labels = dict(zip(labelled["frame"], labelled["label"], strict=True))
    scored = scored.sort_values("stamp_ns").reset_index(drop=True)
    origin = scored[["x", "y"]].iloc[0].to_numpy() if len(scored) else np.zeros(2)
    z0 = float(run.kept["z"].iloc[0]) if len(run.kept) else 0.0
    z = run.kept.set_index("frame")["z"]
    lever = tuple(float(v) for v in run.manifest["mounts"]["lidar"]["translation"])

    factory = MessageFactory.for_ros(2)
    topics = [t for t in TOPICS if labels is not None or "label" not in t]
    if not scored["in_row_flag"].notna().any():
        topics.remove("/agrilog/in_row_flag")
    by_frame = scored.set_index("frame")
    with atomic_output_file(out) as staging:
        writer = open_log_writer(staging, "mcap", factory)
        try:
            for topic in topics:
                writer.add_topic(topic, TOPICS[topic])
            t0 = int(scored["stamp_ns"].iloc[0]) if len(scored) else 0
            static = factory.tf_static(t0, [("base_link", "lidar", lever, 0.0)])
            writer.write("/tf_static", t0, factory.serialize(static, TF_TYPE))
            for frame, points in run.iter_clouds():
                if frame not in by_frame.index:
                    continue
                row = by_frame.loc[frame]
                stamp = int(row["stamp_ns"])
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
        finally:
            writer.close()
        with atomic_output_file(timeline_path) as table:
            _timeline(scored, labels).to_parquet(table, index=False)
    return ReviewLog(out, timeline_path, len(scored), tuple(topics))


def _cloud(factory: MessageFactory, stamp_ns: int, points: np.ndarray):
    pts = np.zeros(len(points), point_dtype("compact"))
    for k, name in enumerate(("x", "y", "z", "intensity")):
        pts[name] = points[:, k]
    return factory.cloud(stamp_ns, "lidar", pts, 1, len(pts))


def _timeline(scored: pd.DataFrame, labels: dict[int, str] | None) -> pd.DataFrame:
    """Numbers only, time first: what a plotting tool takes without questions."""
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
    return out
