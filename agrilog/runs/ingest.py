"""`agrilog ingest`: from robot logs to a run of pose-aligned LiDAR clouds.

Two passes over the logs. The first reads the small streams (fixes, heading, in-row flag,
/tf_static) and builds the pose track; the second streams the clouds in batches, places each
batch on the track, decodes and crops the clouds that have a pose, and writes their points.
Every cloud of the log ends up as one row of `frames.parquet`, kept or dropped with its reason.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from agrilog.errors import AgrilogError, ConfigError, MessageDecodeError
from agrilog.logs.pointcloud import cloud_points
from agrilog.logs.sources import LogSet, open_logs
from agrilog.logs.topics import TopicSelection, require_topics, select_topics
from agrilog.manifest import atomic_output_dir, manifest_header, sha256_of, write_manifest
from agrilog.runs.poses import (
    REASON_EMPTY_ROI,
    REASON_UNDECODABLE,
    REASONS,
    FixTrack,
    PoseConfig,
    PoseTrack,
    check_stamps,
    yaw_of_quaternion,
)
from agrilog.runs.run import CLOUDS_FILE, FRAMES_FILE, RUN_MANIFEST, CloudWriter
from agrilog.runs.transforms import RigidTransform, TransformTree

ProgressFn = Callable[[int, int], None]
BATCH = 32


@dataclass(frozen=True)
class IngestConfig:
    """How to read the logs and which clouds to keep. Defaults suit an RTK-guided robot."""

    cloud_topic: str | None = None
    fix_topic: str | None = None
    heading_topic: str | None = None
    flag_topic: str | None = None
    heading_from_track: bool = False
    base_frame: str = "base_link"
    lidar_mount: tuple[float, float, float, float] | None = None  # x, y, z (m), yaw (deg) in base
    antenna_lever: tuple[float, float, float] | None = None  # x, y, z (m) in base
    max_pose_gap_s: float = 0.25
    min_fix_status: int = 2
    max_fix_sigma_m: float = 0.10
    roi_range_m: float = 30.0
    roi_z_m: tuple[float, float] = (-4.0, 4.0)
    min_roi_points: int = 10
    time_source: Literal["header", "log"] = "header"
    salvage: bool = False

    def check(self) -> None:
        """Refuse option values that make no sense."""
        if self.max_pose_gap_s <= 0:
            raise ConfigError(f"--max-pose-gap {self.max_pose_gap_s}: must be positive")
        if self.roi_range_m <= 0 or self.roi_z_m[0] >= self.roi_z_m[1]:
            raise ConfigError(
                f"region of interest range {self.roi_range_m}, z {self.roi_z_m} is empty"
            )
        if self.time_source not in ("header", "log"):
            raise ConfigError(f"--time-source {self.time_source!r}: expected header or log")
        if self.min_fix_status not in (-1, 0, 1, 2):
            raise ConfigError(f"--min-fix-status {self.min_fix_status}: expected -1, 0, 1 or 2")


@dataclass(frozen=True)
class IngestResult:
    """What ingest wrote and counted."""

    run_dir: Path
    manifest: dict[str, Any]
    frames: pd.DataFrame = field(repr=False)

    @property
    def counts(self) -> dict[str, Any]:
        """Clouds seen, kept and dropped per reason."""
        return self.manifest["counts"]


def _stamp(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _read_small_streams(
    logs: LogSet, selection: TopicSelection, config: IngestConfig
) -> dict[str, Any]:
    """Pass 1: fixes, headings, the in-row flag and static transforms."""
    small = [
        c.topic for c in (selection.fix, selection.heading, selection.flag, selection.tf) if c.topic
    ]
    fixes: list[tuple[int, Any]] = []
    headings: list[tuple[int, float]] = []
    flags: list[tuple[int, bool]] = []
    fix_header_stamps: list[int] = []
    tree = TransformTree()
    use_heading = selection.heading.topic if not config.heading_from_track else None
    for raw in logs.messages(small):
        try:
            msg = logs.deserialize(raw)
        except MessageDecodeError:
            continue  # one garbled message on a small stream is skipped, not fatal
        if raw.topic == selection.fix.topic:
            stamp = _stamp(msg)
            fix_header_stamps.append(stamp)
            fixes.append((stamp if config.time_source == "header" else raw.log_time_ns, msg))
        elif raw.topic == use_heading:
            q = msg.orientation if hasattr(msg, "orientation") else msg.quaternion
            t = _stamp(msg) if config.time_source == "header" else raw.log_time_ns
            headings.append((t, yaw_of_quaternion(q.x, q.y, q.z, q.w)))
        elif raw.topic == selection.flag.topic:
            flags.append((raw.log_time_ns, bool(msg.data)))
        elif raw.topic == selection.tf.topic:
            tree.add_message(msg)
    if config.time_source == "header":
        check_stamps(np.array(fix_header_stamps, np.int64), selection.fix.topic or "fix")
    headings.sort()
    return {"fixes": fixes, "headings": headings, "flags": flags, "tree": tree}


def _mounts(
    tree: TransformTree, config: IngestConfig, cloud_frame: str, fix_frame: str, warnings: list[str]
) -> tuple[RigidTransform, str, np.ndarray, str]:
    """LiDAR mount (base <- cloud frame) and antenna lever arm, from options or /tf_static."""
    if config.lidar_mount is not None:
        x, y, z, yaw = config.lidar_mount
        lidar, lidar_src = RigidTransform.from_xyz_yaw((x, y, z), np.radians(yaw)), "options"
    elif (found := tree.lookup(config.base_frame, cloud_frame)) is not None:
        lidar, lidar_src = found, "tf_static"
    else:
        lidar, lidar_src = RigidTransform.identity(), "assumed"
        warnings.append(
            f"no transform {config.base_frame} <- {cloud_frame!r}: the LiDAR is assumed at base_link, "
            "axes aligned (give --lidar-mount)"
        )
    if config.antenna_lever is not None:
        antenna, antenna_src = np.asarray(config.antenna_lever, float), "options"
    elif (found := tree.lookup(config.base_frame, fix_frame)) is not None:
        antenna, antenna_src = found.translation, "tf_static"
    else:
        antenna, antenna_src = np.zeros(3), "assumed"
        warnings.append(
            f"no transform {config.base_frame} <- {fix_frame!r}: the GNSS antenna is assumed at base_link "
            "(give --antenna-lever)"
        )
    return lidar, lidar_src, antenna, antenna_src


class _FlagLookup:
    """The in-row flag nearest in time to a stamp (flags have no header: log time)."""

    def __init__(self, flags: list[tuple[int, bool]], max_gap_ns: float) -> None:
        flags = sorted(flags)
        self.t = np.array([t for t, _ in flags], np.int64)
        self.v = np.array([v for _, v in flags], bool)
        self.max_gap = max_gap_ns

    def at(self, stamps: np.ndarray) -> pd.array:
        out = pd.array([pd.NA] * stamps.size, dtype="boolean")
        if self.t.size == 0:
            return out
        hi = np.clip(np.searchsorted(self.t, stamps), 0, self.t.size - 1)
        lo = np.clip(hi - 1, 0, self.t.size - 1)
        pick = np.where(np.abs(stamps - self.t[lo]) <= np.abs(self.t[hi] - stamps), lo, hi)
        close = np.abs(self.t[pick] - stamps) <= self.max_gap
        out[close] = self.v[pick][close]
        return out


def _crop(points: np.ndarray, mount: RigidTransform, config: IngestConfig) -> np.ndarray:
    """Rotate into base_link axes (origin kept at the sensor) and keep the region of interest."""
    xyz = points[:, :3] @ mount.rotation.T.astype(np.float32)
    r = config.roi_range_m
    z0, z1 = config.roi_z_m
    keep = (
        (np.abs(xyz[:, 0]) <= r) & (np.abs(xyz[:, 1]) <= r) & (xyz[:, 2] >= z0) & (xyz[:, 2] <= z1)
    )
    out = np.empty((int(keep.sum()), 4), np.float32)
    out[:, :3] = xyz[keep]
    out[:, 3] = points[keep, 3]
    return out


def ingest(
    paths: Sequence[Path],
    out_dir: Path,
    config: IngestConfig | None = None,
    *,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> IngestResult:
    """Read the logs of one run and write the run directory `out_dir` (atomically)."""
    config = config or IngestConfig()
    config.check()
    paths = [Path(p) for p in paths]
    warnings: list[str] = []
    with (
        open_logs(paths, salvage=config.salvage) as logs,
        atomic_output_dir(out_dir, force=force) as staging,
    ):
        names = ", ".join(str(p) for p in paths)
        topics = logs.topics()
        selection = select_topics(
            topics,
            {
                "cloud": config.cloud_topic,
                "fix": config.fix_topic,
                "heading": config.heading_topic,
                "flag": config.flag_topic,
            },
        )
        require_topics(selection, names)
        for source in logs.sources:
            if source.salvaged:
                warnings.append(f"{source.path}: {source.salvaged}")
        streams = _read_small_streams(logs, selection, config)
        fixes = FixTrack.from_messages(streams["fixes"], selection.fix.topic)
        projection = fixes.projection(selection.fix.topic)
        heading = streams["headings"]
        track = PoseTrack(
            fixes,
            projection,
            np.array([t for t, _ in heading], np.int64) if heading else None,
            np.array([y for _, y in heading]) if heading else None,
            PoseConfig(config.max_pose_gap_s, config.min_fix_status, config.max_fix_sigma_m),
        )
        if selection.heading.topic and not heading and not config.heading_from_track:
            warnings.append(
                f"{selection.heading.topic}: no usable message; heading from the GNSS track"
            )
        flags = _FlagLookup(streams["flags"], 2 * config.max_pose_gap_s * 1e9)
        total = topics[selection.cloud.topic].count
        frames, cloud_frame, mount_info = _ingest_clouds(
            logs,
            selection,
            config,
            track=track,
            flags=flags,
            tree=streams["tree"],
            fix_frame=fixes.frame_id,
            staging=staging,
            warnings=warnings,
            total=total,
            progress=progress,
        )
        frames.to_parquet(staging / FRAMES_FILE, index=False)
        counts = Counter(frames["reason"][frames["status"] == "dropped"])
        kept = int((frames["status"] == "kept").sum())
        if kept == 0:
            warnings.append("no cloud could be kept: see the drop reasons")
        stamps = frames["stamp_ns"].to_numpy()
        manifest = {
            **manifest_header("run", _config_json(config)),
            "sources": [
                {
                    "path": str(s.path),
                    "format": s.format,
                    "sha256": sha256_of(s.path),
                    "salvaged": s.salvaged,
                }
                for s in logs.sources
            ],
            "topics": {c.role: {"topic": c.topic, "reason": c.reason} for c in selection.choices()},
            "crs": {"epsg": projection.epsg, "name": projection.name},
            "frames": {
                "cloud_frame": cloud_frame,
                "base_frame": config.base_frame,
                "points_frame": "sensor origin, base_link axes",
            },
            "mounts": mount_info,
            "time": {
                "source": config.time_source,
                "start_ns": int(stamps.min()) if stamps.size else 0,
                "end_ns": int(stamps.max()) if stamps.size else 0,
            },
            "heading": {
                "source": track.heading_source,
                "topic": selection.heading.topic if track.heading_source == "topic" else None,
            },
            "flag": {"topic": selection.flag.topic, "aligned_by": "log_time"},
            "counts": {
                "clouds_seen": len(frames),
                "kept": kept,
                "dropped": {reason: int(counts.get(reason, 0)) for reason in REASONS},
            },
            "files": {"frames": FRAMES_FILE, "clouds": CLOUDS_FILE},
            "warnings": warnings,
        }
        write_manifest(staging / RUN_MANIFEST, manifest, "run")
    return IngestResult(run_dir=out_dir, manifest=manifest, frames=frames)


def _config_json(config: IngestConfig) -> dict[str, Any]:
    out = asdict(config)
    for key, value in out.items():
        if isinstance(value, tuple):
            out[key] = list(value)
    return out


def _ingest_clouds(
    logs: LogSet,
    selection: TopicSelection,
    config: IngestConfig,
    *,
    track: PoseTrack,
    flags: _FlagLookup,
    tree: TransformTree,
    fix_frame: str,
    staging: Path,
    warnings: list[str],
    total: int,
    progress: ProgressFn | None,
) -> tuple[pd.DataFrame, str, dict[str, Any]]:
    """Pass 2: stream the clouds in batches, place, decode, crop and write them."""
    writer = CloudWriter(staging / CLOUDS_FILE)
    rows: list[dict[str, Any]] = []
    state: dict[str, Any] = {
        "mount": None,
        "antenna": None,
        "cloud_frame": "",
        "last_stamp": None,
        "first_decode_error": "",
    }
    batch: list[tuple[int, int, str, Any]] = []

    def flush() -> None:
        if not batch:
            return
        stamps = np.array([b[0] for b in batch], np.int64)
        mount = state["mount"] or RigidTransform.identity()
        poses = track.sample(
            stamps, state["antenna"] if state["antenna"] is not None else np.zeros(3)
        )
        in_row = flags.at(stamps)
        yaw_c, yaw_s = np.cos(poses.yaw), np.sin(poses.yaw)
        t = mount.translation
        for i, (stamp, log_time, source, msg) in enumerate(batch):
            reason = str(poses.reason[i])
            n_total = n_valid = n_roi = 0
            if msg is None:
                reason = REASON_UNDECODABLE
            elif not reason:
                try:
                    points, n_total = cloud_points(msg)
                except MessageDecodeError as err:
                    reason = REASON_UNDECODABLE
                    state["first_decode_error"] = state["first_decode_error"] or str(err)
                    if len(warnings) < 20:
                        warnings.append(f"{selection.cloud.topic} at {stamp / 1e9:.3f} s: {err}")
                else:
                    n_valid = len(points)
                    roi = _crop(points, mount, config)
                    n_roi = len(roi)
                    if n_roi < config.min_roi_points:
                        reason = REASON_EMPTY_ROI
                    else:
                        writer.add(len(rows), roi)
            kept = not reason
            rows.append(
                {
                    "frame": len(rows),
                    "source": source,
                    "stamp_ns": stamp,
                    "log_time_ns": log_time,
                    "status": "kept" if kept else "dropped",
                    "reason": reason,
                    "points_total": n_total,
                    "points_valid": n_valid,
                    "points_roi": n_roi,
                    "x": poses.x[i],
                    "y": poses.y[i],
                    "z": poses.z[i],
                    "yaw": poses.yaw[i],
                    "sensor_x": poses.x[i] + yaw_c[i] * t[0] - yaw_s[i] * t[1],
                    "sensor_y": poses.y[i] + yaw_s[i] * t[0] + yaw_c[i] * t[1],
                    "sensor_z": poses.z[i] + t[2],
                    "fix_status": int(poses.fix_status[i]),
                    "fix_sigma_m": poses.fix_sigma_m[i],
                    "dt_fix_s": poses.dt_fix_s[i],
                    "in_row_flag": in_row[i],
                }
            )
        batch.clear()
        if progress is not None:
            progress(len(rows), total)

    mount_info: dict[str, Any] = {
        "lidar": {**RigidTransform.identity().as_dict(), "source": "assumed"},
        "antenna": {"translation": [0.0, 0.0, 0.0], "source": "assumed"},
    }
    for raw in logs.messages([selection.cloud.topic]):
        source = logs.sources[raw.source].path.name
        try:
            msg = logs.deserialize(raw)
            header_stamp = _stamp(msg)
        except MessageDecodeError:
            msg, header_stamp = None, raw.log_time_ns
        if state["mount"] is None and msg is not None:
            state["cloud_frame"] = msg.header.frame_id
            mount, lidar_src, antenna, antenna_src = _mounts(
                tree, config, msg.header.frame_id, fix_frame, warnings
            )
            state["mount"], state["antenna"] = mount, antenna
            mount_info = {
                "lidar": {**mount.as_dict(), "source": lidar_src},
                "antenna": {
                    "translation": [round(float(v), 6) for v in antenna],
                    "source": antenna_src,
                },
            }
        stamp = header_stamp if config.time_source == "header" else raw.log_time_ns
        if config.time_source == "header" and msg is not None:
            last = state["last_stamp"]
            if last is not None and stamp < last:
                check_stamps(np.array([last, stamp], np.int64), selection.cloud.topic)
            check_stamps(np.array([stamp], np.int64), selection.cloud.topic)
            state["last_stamp"] = stamp
        batch.append((stamp, raw.log_time_ns, source, msg))
        if len(batch) >= BATCH:
            flush()
    flush()
    writer.close()
    if not rows:
        raise AgrilogError(f"{selection.cloud.topic}: the topic is listed but holds no message")
    if state["first_decode_error"] and all(r["reason"] == REASON_UNDECODABLE for r in rows):
        raise MessageDecodeError(
            f"{selection.cloud.topic}: none of {len(rows)} clouds decodes; first: {state['first_decode_error']}"
        )
    return pd.DataFrame(rows), state["cloud_frame"], mount_info
