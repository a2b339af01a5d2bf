"""`agrilog ingest`: from robot logs to a run of pose-aligned LiDAR clouds.

One streaming pass over the logs in log-time order. Fixes, headings, the in-row flag and
/tf_static accumulate as they come; each cloud waits in a short queue until the fixes and
headings that bracket its stamp have arrived, then is placed on the pose track, decoded, cropped
and written (the aligner, `agrilog.runs.align`). Memory stays bounded by that queue, whatever the
length of the run. Every cloud of the log ends up as one row of `frames.parquet`, kept or dropped
with its reason.
"""

from __future__ import annotations

import contextlib
import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.errors import (
    AgrilogError,
    ConfigError,
    LogReadError,
    MessageDecodeError,
    StampError,
    TopicNotFoundError,
)
from agrilog.fleet import Outcome, distinct_names, expand_logs, run_tasks
from agrilog.logs.backend import SALVAGED_NO_CLOUD
from agrilog.logs.messages import FIX_TYPE, NO_ORIENTATION
from agrilog.logs.sources import open_logs
from agrilog.logs.timespan import check_one_recording, recorder_clock_off, slow_fixes_hint
from agrilog.logs.topics import (
    TopicChoice,
    check_one_sensor,
    headings_unset,
    require_topics,
    rtk_shares,
    select_topics,
    unread_clouds,
)
from agrilog.manifest import (
    atomic_output_dir,
    manifest_header,
    sha256_in_background,
    write_manifest,
)
from agrilog.runs.align import (
    CLOCKS_REFUSED_S,
    FRAME_POSE_COLUMNS,
    ProgressFn,
    StreamAligner,
    clocks_apart,
    stream_clocks_apart,
)
from agrilog.runs.clock_steps import (
    dense_spans,
    interleaved_gap_m,
    stepped_spans,
    twice_held_s,
    within,
)
from agrilog.runs.config import IngestConfig
from agrilog.runs.health import health_manifest
from agrilog.runs.poses import (
    HEADING_CHECK_DEG,
    REASON_DUPLICATE,
    REASON_STAMP_ORDER,
    REASON_UNDECODABLE,
    REASONS,
    FixTrack,
    fix_warnings,
    heading_against_course,
    why_no_fix,
)
from agrilog.runs.run import CLOUDS_FILE, FRAMES_FILE, RUN_MANIFEST, drop_clouds
from agrilog.runs.summary import RunSummary

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IngestResult:
    """What ingest wrote and counted."""

    run_dir: Path
    manifest: dict[str, Any]
    frames: pd.DataFrame = field(repr=False)

    @property
    def counts(self) -> dict[str, Any]:
        """Clouds seen, kept and dropped per reason (the manifest's dict)."""
        return self.manifest["counts"]

    @property
    def summary(self) -> RunSummary:
        """The run's typed summary, what the CLI reports."""
        return RunSummary.from_manifest(self.run_dir, self.manifest)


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
    with (
        open_logs(paths, salvage=config.salvage) as logs,
        sha256_in_background([s.path for s in logs.sources]) as digest,
        atomic_output_dir(out_dir, force=force, manifest=RUN_MANIFEST) as staging,
    ):
        if log.isEnabledFor(logging.DEBUG):
            for source in logs.sources:
                topics_of = {t: i.count for t, i in source.topics().items()}
                log.debug("%s: %s, log times %s, topics %s", source.path, source.format,
                          source.time_range(), topics_of)  # fmt: skip
        # What is known of the logs before the read; the aligner's own warnings follow it.
        before_read = check_one_recording(logs.sources, config.max_split_gap_s)
        clock = recorder_clock_off(logs.sources) if config.time_source == "log" else None
        if clock:  # the run would be stamped by it
            before_read.append(
                f"--time-source log: {clock}; the header stamps may be the right ones"
            )
        topics = logs.topics()
        selection = select_topics(
            topics,
            {
                "cloud": config.cloud_topic,
                "fix": config.fix_topic,
                "heading": config.heading_topic,
                "flag": config.flag_topic,
            },
            {} if config.fix_topic else rtk_shares(logs, topics),
            {}
            if config.heading_topic or config.heading_from_track
            else headings_unset(logs, topics),
        )
        if config.heading_from_track and selection.heading.topic:
            unread = TopicChoice("heading", None, "not read: --heading-from-track (GNSS course)")
            selection = replace(selection, heading=unread)
        if selection.cloud.topic is None:
            for source in logs.sources:
                if source.salvaged.startswith(SALVAGED_NO_CLOUD):
                    raise LogReadError(source.path, source.salvaged)
        require_topics(selection, ", ".join(str(p) for p in paths))
        before_read += check_one_sensor(logs.sources, selection.cloud)
        before_read += [
            f"{c.role} topic {c.topic}: {c.reason}"
            for c in (selection.cloud, selection.fix, selection.heading)
            if c.ambiguous
        ]
        unread = unread_clouds(selection, topics)
        before_read += [unread] if unread else []
        for choice in selection.choices():
            log.info("%s topic: %s (%s)", choice.role, choice.topic or "none", choice.reason)
        work = StreamAligner(logs, selection, config, staging, progress)
        work.run()
        zone = work.zone_came_late()
        if work.mounts_came_late() or zone:
            log.info(
                "the %s came after the first clouds: reading the log again with them",
                "UTM zone of the fixes" if zone else "mounts",
            )
            known = (work.tree, work.fix_frame)
            work = StreamAligner(logs, selection, config, staging, progress, known=known, zone=zone)
            work.run()
        work.warnings.extend(before_read)
        # After the read: what --salvage skipped of an indexed log is known only then.
        work.warnings.extend(f"{s.path}: {s.salvaged}" for s in logs.sources if s.salvaged)
        fix_topic = selection.fix.topic
        if not work.fixes and work.undecodable[fix_topic]:
            raise MessageDecodeError(
                f"{fix_topic}: none of its {work.undecodable[fix_topic]} messages decodes; first: "
                f"{work.first_undecodable[fix_topic]}"
            )
        if not work.fixes:
            raise TopicNotFoundError(f"{fix_topic}: no NavSatFix message in the log")
        for topic, n in sorted(work.undecodable.items()):
            if topic != selection.cloud.topic:  # clouds: their own drop reason, 'undecodable'
                work.warnings.append(
                    f"{topic}: {n} messages do not decode and were skipped; first: "
                    f"{work.first_undecodable[topic]}"
                )
        if work.projection is None:
            raise TopicNotFoundError(
                f"{selection.fix.topic}: {len(work.fixes)} NavSatFix messages but not a single fix "
                f"({why_no_fix(work.fixes)})"
            )
        _check_one_track(work, fix_topic)
        if not work.rows:
            raise AgrilogError(f"{selection.cloud.topic}: the topic is listed but holds no message")
        frames = work.frames()
        undecodable = int((frames["reason"] == REASON_UNDECODABLE).sum())
        if work.first_decode_error and undecodable == len(frames):
            raise MessageDecodeError(
                f"{selection.cloud.topic}: none of {len(frames)} clouds decodes; first: "
                f"{work.first_decode_error}"
            )
        if work.first_decode_error:
            work.warnings.append(
                f"{selection.cloud.topic}: {undecodable} of {len(frames)} clouds do not decode "
                f"(dropped as undecodable); the first, stamped {work.first_decode_stamp / 1e9:.3f} s: "
                f"{work.first_decode_error}"
            )
        if selection.heading.topic and not work.headings and not config.heading_from_track:
            if work.headings_refused:
                raise TopicNotFoundError(
                    f"{selection.heading.topic}: none of {work.headings_refused} messages holds "
                    f"an orientation ({NO_ORIENTATION}); pass --heading-from-track to use the "
                    "GNSS course instead"
                )
            work.warnings.append(f"{selection.heading.topic}: no usable message")
        elif work.headings_refused:
            work.warnings.append(
                f"{selection.heading.topic}: {work.headings_refused} messages without an "
                f"orientation ({NO_ORIENTATION}) skipped"
            )
        if work.heading_source == "topic":
            work.warnings.extend(_heading_warning(frames, selection.heading.topic))
        if work.lanes_untaken:
            work.warnings.append(
                f"heading from the GNSS course: the lane ahead (health_lane_*, the obstacle "
                f"check) is left out of {work.lanes_untaken} clouds, since a lane laid along the "
                "course misses the robot's own heading by its sideslip (degrees, 0.3 m at 8 m) "
                "and reads the row's canopy as an obstacle; a heading topic gives it"
            )
        heading_read = work.heading_source == "topic" and selection.heading.topic
        if config.time_source == "header" and not recorder_clock_off(logs.sources):
            off = _stamps_off_the_log(frames, selection.cloud.topic)
            work.warnings.extend([off] if off else [])
        if config.time_source == "header":
            streams_apart = [(selection.cloud.topic, clocks_apart(frames, work.fix_lags), "pose")]
            if heading_read:
                apart = stream_clocks_apart(work.heading_lags, work.fix_lags)
                streams_apart.append((selection.heading.topic, apart, "heading"))
            for topic, apart, got in streams_apart:
                if apart is not None:
                    work.warnings.append(
                        _clock_apart_said(topic, selection.fix.topic, apart, got, config)
                    )
        fix_stamps = np.unique(work.fix_t)  # the aligner's sorted stamps, repeats dropped
        stepped = _drop_seconds_held_twice(frames, work, fix_stamps, config, staging)
        work.warnings.extend([f"{selection.cloud.topic}: {stepped}"] if stepped else [])
        streams = [(selection.fix.topic, fix_stamps, "fixes")]
        if heading_read:
            streams.append((selection.heading.topic, np.unique(work.heading_t), "headings"))
        for topic, stamps, what in streams:
            if stamps.size > 2:
                interval_s = float(np.median(np.diff(stamps))) / 1e9
                slow = slow_fixes_hint(topic, interval_s, config.max_pose_gap_s, what)
                work.warnings.extend([slow] if slow else [])
        frames.to_parquet(staging / FRAMES_FILE, index=False)
        dropped = Counter(frames["reason"][frames["status"] == "dropped"])
        kept = int((frames["status"] == "kept").sum())
        log.info("%d of %d clouds kept", kept, len(frames))
        for reason, n in sorted(dropped.items()):
            log.info("%d dropped: %s", n, reason)
        if dropped[REASON_DUPLICATE]:
            work.warnings.append(
                f"{selection.cloud.topic}: {dropped[REASON_DUPLICATE]} clouds repeat the stamp and "
                "size of one just before (the same message twice: a log given twice, split files "
                "that overlap, a recorder that wrote it twice; or a driver that stamped a new "
                "cloud with the last one's stamp); dropped as duplicate"
            )
        other_fixes = sorted(
            t for t, info in topics.items() if info.msgtype == FIX_TYPE and t != fix_topic
        )
        work.warnings.extend(
            fix_warnings(work.fixes, work.projection, work.pose_config, fix_topic, other_fixes)
        )
        for early in (
            work.cloud_order.warning("clouds are", f"dropped as {REASON_STAMP_ORDER}"),
            work.fix_order.warning("fixes are", "skipped"),
            work.restamped_fixes_warning(),
        ):
            work.warnings.extend([early] if early else [])
        if kept == 0:
            work.warnings.append("no cloud could be kept: see the drop reasons")
        stamps = frames["stamp_ns"].to_numpy()
        manifest = {
            **manifest_header("run", _config_json(config)),
            "sources": [
                {
                    "path": str(s.path),
                    "format": s.format,
                    "sha256": digest(s.path),
                    "salvaged": s.salvaged,
                }
                for s in logs.sources
            ],
            "topics": {c.role: {"topic": c.topic, "reason": c.reason} for c in selection.choices()},
            "crs": {"epsg": work.projection.epsg, "name": work.projection.name},
            "frames": {
                "cloud_frame": work.cloud_frame,
                "base_frame": config.base_frame,
                "points_frame": "sensor origin, base_link axes",
            },
            "mounts": work.mount_info,
            "time": {
                "source": config.time_source,
                "start_ns": int(stamps.min()),
                "end_ns": int(stamps.max()),
            },
            "heading": {
                "source": work.heading_source,
                "topic": selection.heading.topic if work.heading_source == "topic" else None,
            },
            "flag": {"topic": selection.flag.topic, "aligned_by": "log_time"},
            "counts": {
                "clouds_seen": len(frames),
                "kept": kept,
                "dropped": {reason: int(dropped.get(reason, 0)) for reason in REASONS},
            },
            "files": {"frames": FRAMES_FILE, "clouds": CLOUDS_FILE},
            "health": health_manifest(config.lane_half_width_m),
            "warnings": work.warnings,
        }
        write_manifest(staging / RUN_MANIFEST, manifest, "run")
    return IngestResult(run_dir=out_dir, manifest=manifest, frames=frames)


STAMPS_OFF_S = 86400.0  # header stamps a day from the log times: a clock set wrong, no latency


def _stamps_off_the_log(frames: pd.DataFrame, topic: str | None) -> str | None:
    """A line where the clouds' header stamps lie a day or more from the log's times, or None.

    The run is timed by the stamps: every clock time of its review and export would be theirs.
    (`inspect` warns of the same; where the recorder's clock is the wrong one, nothing is said.)
    """
    off_s = float(np.median(frames["log_time_ns"] - frames["stamp_ns"])) / 1e9
    if abs(off_s) < STAMPS_OFF_S:
        return None
    span = (
        f"{abs(off_s) / (365.25 * 86400):.0f} years"
        if abs(off_s) > 1e8
        else f"{abs(off_s) / 86400:.0f} days"
    )
    return (
        f"{topic}: header stamps {span} {'behind' if off_s > 0 else 'ahead of'} the log times "
        "(a clock set wrong, not latency): the run is timed by them, and so are the clock times "
        "of its review and export; ingest with --time-source log to time it by the recorder"
    )


def _heading_warning(frames: pd.DataFrame, topic: str | None) -> list[str]:
    """One line where the heading topic's yaw is not the way the robot drove."""
    kept = frames[frames["status"] == "kept"]
    found = heading_against_course(
        kept["stamp_ns"].to_numpy(),
        kept["x"].to_numpy(float),
        kept["y"].to_numpy(float),
        kept["yaw"].to_numpy(float),
    )
    if found is None or found[0] <= HEADING_CHECK_DEG:
        return []
    off, driving_s = found
    return [
        f"{topic}: its yaw and the GNSS course over ground differ by a median {off:.0f} degrees "
        f"over {driving_s:.0f} s of driving (an IMU without a north reference, one mounted "
        "turned, or a magnetic heading?); where it is no true-north ENU heading, ingest with "
        "--heading-from-track"
    ]


# The stamps alone cannot tell a clock that is off from a driver that delivers late.
_EITHER_CLOCK_OR_LATE = (
    "if their clocks differ, each cloud got the {got} of another moment (ingest with "
    "--time-source log); if a driver delivered its messages late, the stamps are right"
)


def _clock_apart_said(
    topic: str | None, fix_topic: str | None, apart: float, got: str, config: IngestConfig
) -> str:
    """The warning for clouds or headings stamped `apart` s from the fixes' (`clocks_apart`).

    Past CLOCKS_REFUSED_S it is a StampError instead, unless --time-source header: no recorder
    lags that long, so a clock is off (a receiver in GPS time, 18 s), and each cloud would get
    the pose or the heading of another moment.
    """
    what = "clouds" if got == "pose" else "headings"
    side = "behind" if apart > 0 else "ahead"
    skew = (
        f"{topic} and {fix_topic}: their header stamps are {abs(apart):.2f} s apart against "
        f"the log's time ({what} {side})"
    )
    if abs(apart) > CLOCKS_REFUSED_S and not config.trust_stamps:
        both = "both" if got == "pose" else "all"
        raise StampError(
            f"{skew}: each cloud would get the {got} of another moment; nothing was written: "
            f"ingest with --time-source log (the recorder's clock for {both}), or "
            "--time-source header to keep the stamps as they are"
        )
    return f"{skew}: {_EITHER_CLOCK_OR_LATE.format(got=got)}"


def _check_one_track(work: StreamAligner, fix_topic: str | None) -> None:
    """Refuse fixes that zigzag between two tracks all along (`interleaved_gap_m`)."""
    track = FixTrack.from_rows(work.fixes)  # in stamp order
    placed = track.positioned()
    if placed.sum() < 2 or work.projection is None:
        return
    gap = interleaved_gap_m(*work.projection.to_xy(track.lon[placed], track.lat[placed]))
    if gap is not None:
        raise ConfigError(
            f"{fix_topic}: its fixes zigzag between two tracks a median {gap:.2f} m apart, "
            "each fix a leap from the one before and next to the one two before (two receivers "
            "publishing on one topic?): every cloud's pose would blend the two; nothing was "
            "written"
        )


def _drop_seconds_held_twice(
    frames: pd.DataFrame,
    work: StreamAligner,
    fix_stamps: np.ndarray,
    config: IngestConfig,
    staging: Path,
) -> str | None:
    """Drop the kept clouds of seconds the log holds twice (`clock_steps`); the warning's words.

    Their poses blend fixes of both passes through those seconds, so each is dropped as
    stamp_order with the clouds a pose gap around them, and its points leave clouds.parquet.
    """
    clouds = frames.loc[frames["reason"] != REASON_DUPLICATE, "stamp_ns"].to_numpy(np.int64)
    dense = dense_spans(clouds, fix_stamps)
    if not len(dense):  # nearly every log: its fixes need no placing to tell
        return None
    stamps = np.asarray(work.fix_t, np.int64)  # one per work.fixes row
    lat_lon = np.array([row[1:3] for row in work.fixes], np.float64).reshape(-1, 2)
    placed = np.isfinite(lat_lon).all(axis=1)  # placeholders without a position left out
    order = np.flatnonzero(placed)[np.argsort(stamps[placed], kind="stable")]
    x, y = work.projection.to_xy(lat_lon[order, 1], lat_lon[order, 0])
    spans = stepped_spans(dense, stamps[order], x, y)
    if not len(spans):
        return None
    margin = int(config.max_pose_gap_s * 1e9)
    hit = (
        within(frames["stamp_ns"].to_numpy(np.int64), spans, margin)
        & (frames["status"] == "kept").to_numpy()
    )
    if not hit.any():
        return None
    frames.loc[hit, ["status", "reason"]] = ["dropped", REASON_STAMP_ORDER]
    frames.loc[hit, [c for c in FRAME_POSE_COLUMNS if c != "fix_status"]] = np.nan
    drop_clouds(staging / CLOUDS_FILE, set(frames.loc[hit, "frame"].astype(int)))
    first = int(spans[:, 0].min())
    held = max(twice_held_s(clouds, spans), twice_held_s(fix_stamps, spans))
    return (
        f"the log holds about {held:.1f} s twice from {first / 1e9:.3f} s (a clock stepped back "
        f"while it recorded): {int(hit.sum())} clouds of those seconds are dropped as "
        f"{REASON_STAMP_ORDER}, since each would get a pose blended from the two passes' fixes"
    )


def _config_json(config: IngestConfig) -> dict[str, Any]:
    out = asdict(config)
    for key, value in out.items():
        if isinstance(value, tuple):
            out[key] = list(value)
    return out


@dataclass(frozen=True)
class IngestJob:
    """One log of a fleet, to be ingested into its own run directory (picklable)."""

    log: Path
    out_dir: Path
    config: IngestConfig
    force: bool


def _ingest_job(job: IngestJob) -> RunSummary:
    return ingest([job.log], job.out_dir, job.config, force=job.force).summary


def ingest_each(
    logs: Sequence[Path | str],
    out_root: Path,
    config: IngestConfig | None = None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> list[Outcome[RunSummary]]:
    """Ingest every log into its own run under `out_root`, in parallel; a failure stops no other.

    Runs are named after the logs (stems, with parent folders where stems clash). Each outcome's
    value is the run's `RunSummary`.
    """
    config = config or IngestConfig()
    config.check()
    paths = expand_logs(logs)
    out_root = Path(out_root)
    try:
        out_root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AgrilogError(
            f"{out_root}: cannot create the output directory ({err.strerror})"
        ) from err
    jobs = [
        IngestJob(path, out_root / name, config, force)
        for path, name in zip(paths, distinct_names(paths), strict=True)
    ]
    try:
        outcomes = run_tasks(
            _ingest_job,
            jobs,
            [str(p) for p in paths],
            workers=workers,
            scheduler=scheduler,
            progress=progress,
            keeps="runs",
            output_of=lambda job: job.out_dir / RUN_MANIFEST,
        )
    finally:
        with contextlib.suppress(OSError):  # made above: no run written (failed, interrupted)
            out_root.rmdir()  # leaves nothing; a folder with runs in it stays (rmdir refuses)
    return outcomes
