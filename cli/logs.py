"""`agrilog inspect` and `agrilog ingest`: look into logs, and turn them into a run."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from ._common import (
    JsonFlag,
    console,
    exit_empty,
    exit_on_failures,
    print_json,
    print_warnings,
    progress_bar,
    reported_errors,
)
from .choices import LANE_HALF_WIDTH_M, TimeSource
from .options import Force, Quiet, Scheduler, Workers, floats, more_than_zero

if TYPE_CHECKING:
    from agrilog.fleet import Outcome
    from agrilog.runs.summary import RunSummary

LogsArg = Annotated[
    list[Path],
    typer.Argument(
        help="Log files, rosbag2 directories, folders of logs or globs (MCAP, .bag, rosbag2)."
    ),
]
CloudTopic = Annotated[
    str | None, typer.Option(help="PointCloud2 topic (default: picked by type).")
]
FixTopic = Annotated[str | None, typer.Option(help="NavSatFix topic (default: picked by type).")]
HeadingTopic = Annotated[
    str | None,
    typer.Option(
        help="Imu or QuaternionStamped heading topic (ENU yaw); an Odometry, PoseStamped or "
        "PoseWithCovarianceStamped topic is read when named here (its world frame must be "
        "ENU, e.g. robot_localization's map)."
    ),
]
FlagTopic = Annotated[str | None, typer.Option(help="std_msgs/Bool in-row flag topic.")]
Salvage = Annotated[bool, typer.Option("--salvage", help="Read a damaged MCAP up to its damage.")]


def _time(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="milliseconds")


def inspect_command(
    logs: LogsArg,
    cloud_topic: CloudTopic = None,
    fix_topic: FixTopic = None,
    heading_topic: HeadingTopic = None,
    flag_topic: FlagTopic = None,
    salvage: Salvage = False,
    as_json: JsonFlag = False,
) -> None:
    """Show a log's topics, types, counts, rates and stamps, and which topics ingest would read."""
    from agrilog.fleet import expand_patterns
    from agrilog.logs.inspect import inspect_logs

    with reported_errors():
        named = {
            "cloud": cloud_topic,
            "fix": fix_topic,
            "heading": heading_topic,
            "flag": flag_topic,
        }
        report = inspect_logs(expand_patterns(logs), salvage=salvage, named=named)
    if as_json:
        print_json(report.as_dict())
        return
    for log in report.logs:
        console.print(
            f"[bold]{log.path}[/]  {log.format}, {log.size_bytes / 1e6:.1f} MB, "
            f"{_time(log.start_ns)} .. {_time(log.end_ns)}"
        )
        if log.salvaged:
            console.print(f"  [yellow]{log.salvaged}[/]")
    table = Table("topic", "type", "count", "rate Hz", "logged - stamp s", "note", title="topics")
    for t in report.topics:
        table.add_row(
            t.topic,
            t.msgtype,
            str(t.count),
            f"{t.rate_hz:.1f}" if t.rate_hz else "-",
            f"{t.stamp_offset_s:+.3f}" if t.stamp_offset_s is not None else "-",
            "" if t.decodable else f"[yellow]skipped: {t.problem}[/]",
        )
    console.print(table)
    picks = Table("role", "topic", "why", title="what ingest would read")
    for choice in report.selection:
        picks.add_row(choice.role, choice.topic or "[red]none[/]", choice.reason)
    console.print(picks)
    print_warnings(report.warnings)


def ingest_command(
    logs: LogsArg,
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="Run directory to write (with --each: the runs' folder)."),
    ],
    each: Annotated[
        bool,
        typer.Option(
            "--each",
            help="Every log is a run of its own, written to OUT/<name>: the log's file name, "
            "prefixed by its folders where two logs share one (sim/run.mcap, bent/run.mcap: "
            "sim-run, bent-run); without it, the logs are the split files of one run.",
        ),
    ] = False,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    cloud_topic: CloudTopic = None,
    fix_topic: FixTopic = None,
    heading_topic: HeadingTopic = None,
    flag_topic: FlagTopic = None,
    heading_from_track: Annotated[
        bool,
        typer.Option("--heading-from-track", help="Ignore heading topics; use the GNSS course."),
    ] = False,
    base_frame: Annotated[
        str, typer.Option(help="The robot's body frame in /tf_static.")
    ] = "base_link",
    lidar_mount: Annotated[
        str | None,
        typer.Option(
            help="x,y,z,yaw_deg of the LiDAR in base_link, where /tf_static lacks it (or has "
            "it wrong: the option replaces it, and a warning says so)."
        ),
    ] = None,
    antenna_lever: Annotated[
        str | None, typer.Option(help="x,y,z of the GNSS antenna in base_link.")
    ] = None,
    max_pose_gap: Annotated[
        float,
        typer.Option(
            callback=more_than_zero,
            help="Longest time (s, > 0) from a cloud to its nearer fix; the two fixes around it may "
            "be at most twice this apart (GNSS slower than 2 Hz needs more: ingest says how much).",
        ),
    ] = 0.25,
    min_fix_status: Annotated[
        int,
        typer.Option(
            min=-1,
            max=2,
            help="Least NavSatStatus kept: 2 RTK (GBAS), 1 SBAS, 0 any fix, -1 even no fix.",
        ),
    ] = 2,
    max_fix_sigma: Annotated[
        float,
        typer.Option(
            callback=more_than_zero,
            help="Largest horizontal fix sigma (m, > 0) from the covariance.",
        ),
    ] = 0.10,
    roi_range: Annotated[
        float,
        typer.Option(
            callback=more_than_zero, help="Keep points within this many metres (> 0) in x and y."
        ),
    ] = 30.0,
    time_source: Annotated[
        TimeSource | None,
        typer.Option(
            help="header: message stamps (the default; clouds and fixes whose clocks are "
            "seconds apart are refused unless it is given); log: recording time.",
            show_default=False,
        ),
    ] = None,
    salvage: Salvage = False,
    max_split_gap: Annotated[
        float,
        typer.Option(
            min=0, help="Longest gap (s) between split files of one run; farther apart: --each."
        ),
    ] = 300.0,
    lane_half_width: Annotated[
        float,
        typer.Option(
            min=0,
            help="Half the width (m) the robot sweeps: the lane ahead, along the path it drove "
            "next, whose blocking the health detector watches for obstacles.",
        ),
    ] = LANE_HALF_WIDTH_M,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Align every LiDAR cloud with the RTK pose at its time, and write a run directory."""
    if heading_from_track and heading_topic is not None:  # silence would mislead
        raise typer.BadParameter(
            f"--heading-topic {heading_topic} would be ignored: --heading-from-track reads no "
            "heading topic; give one of the two",
            param_hint="--heading-from-track",
        )
    from agrilog.fleet import expand_logs, in_fleet
    from agrilog.runs.ingest import IngestConfig, ingest, ingest_each

    quiet = quiet or as_json
    with reported_errors():
        config = IngestConfig(
            cloud_topic=cloud_topic,
            fix_topic=fix_topic,
            heading_topic=heading_topic,
            flag_topic=flag_topic,
            heading_from_track=heading_from_track,
            base_frame=base_frame,
            lidar_mount=floats(lidar_mount, 4, "x,y,z,yaw_deg", "--lidar-mount")
            if lidar_mount
            else None,  # type: ignore[arg-type]
            antenna_lever=floats(antenna_lever, 3, "x,y,z", "--antenna-lever")
            if antenna_lever
            else None,  # type: ignore[arg-type]
            max_pose_gap_s=max_pose_gap,
            min_fix_status=min_fix_status,
            max_fix_sigma_m=max_fix_sigma,
            roi_range_m=roi_range,
            time_source=time_source or "header",  # type: ignore[arg-type]
            trust_stamps=time_source == "header",
            salvage=salvage,
            max_split_gap_s=max_split_gap,
            lane_half_width_m=lane_half_width,
        )
        if in_fleet(workers, scheduler, many=each):
            with progress_bar("ingesting logs", enabled=not quiet) as progress:
                outcomes = ingest_each(
                    logs,
                    out,
                    config,
                    workers=workers,
                    scheduler=scheduler,
                    force=force,
                    progress=progress,
                )
        else:
            with progress_bar("ingesting clouds", enabled=not quiet) as progress:
                result = ingest(expand_logs(logs), out, config, force=force, progress=progress)
            summary = result.summary
            if as_json:
                print_json(run_json(summary))
            else:
                print_run_summary(summary)
            if summary.counts.kept == 0:
                exit_empty(_no_cloud_kept(summary))
            return
    if as_json:
        print_json(runs_json(out, outcomes))
        exit_on_failures(outcomes)
        return
    table = Table("log", "run", "kept", "dropped", title=f"ingested into {out}")
    for o in outcomes:
        if o.value is not None:
            counts = o.value.counts
            table.add_row(o.name, o.value.run_dir.name, str(counts.kept), str(counts.dropped_total))
        else:
            table.add_row(o.name, "[red]failed[/]", "-", "-")
    console.print(table)
    exit_on_failures(outcomes)
    empty = [o.value for o in outcomes if o.value is not None and o.value.counts.kept == 0]
    if empty:
        exit_empty("; ".join(_no_cloud_kept(run) for run in empty))


def _no_cloud_kept(run: RunSummary) -> str:
    reasons = ", ".join(f"{n} {r}" for r, n in run.counts.dropped.items() if n)
    return f"{run.run_dir}: no cloud kept of {run.counts.seen} ({reasons}); see its frames.parquet"


def print_run_summary(run: RunSummary) -> None:
    """The run's counts, topics and warnings as a person reads them."""
    console.print(f"[green]wrote[/] {run.run_dir} ({run.crs}, heading from {run.heading_source})")
    table = Table("clouds", "count", title="frames")
    table.add_row("seen", str(run.counts.seen))
    table.add_row("kept", str(run.counts.kept))
    for reason, n in run.counts.dropped.items():
        if n:
            table.add_row(f"dropped: {reason}", str(n))
    console.print(table)
    for role, choice in run.topics.items():
        console.print(f"  {role:8s} {choice.topic or '-':28s} {choice.reason}")
    print_warnings(run.warnings)


def run_json(run: RunSummary) -> dict[str, Any]:
    """`ingest --json` of one run (schemas/cli-ingest.schema.json)."""
    return {
        "run_dir": str(run.run_dir),
        "crs": run.crs,
        "heading_source": run.heading_source,
        "counts": run.counts.as_dict(),
        "topics": {role: {"topic": c.topic, "reason": c.reason} for role, c in run.topics.items()},
        "warnings": list(run.warnings),
    }


def runs_json(out: Path, outcomes: list[Outcome[RunSummary]]) -> dict[str, Any]:
    """`ingest --each --json`: one entry per log, its run's counts or why it failed."""
    return {
        "out": str(out),
        "runs": [
            {
                "log": o.name,
                "run_dir": None if o.value is None else str(o.value.run_dir),
                "counts": None if o.value is None else o.value.counts.as_dict(),
                "error": o.error,
            }
            for o in outcomes
        ],
        "failed": sum(not o.ok for o in outcomes),
    }
