"""`agrilog simulate`: a realistic vineyard run written as a real log."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ._common import JsonFlag, console, exit_empty, print_json, progress_bar, reported_errors
from .choices import (
    CHAMPAGNE,
    ConditionRows,
    GnssDriver,
    Layout,
    LogFormat,
    Sensor,
    Storage,
    Vineyard,
)
from .options import Force, Quiet, floats, span, usage_errors

if TYPE_CHECKING:
    from agrilog.simulation.simulate import SimulationConfig, SimulationResult


def simulate_command(
    out: Annotated[
        Path,
        typer.Argument(help="Directory to write the log, field.geojson and truth.parquet into."),
    ],
    vineyard: Annotated[
        Vineyard,
        typer.Option(
            help="narrow: 1.0-1.5 m rows, the robot straddles a vine row; "
            "wide: 2.0-3.0 m, it drives between two rows; orchard: 3.0-3.5 m between "
            "trellised fruit walls up to 3 m high."
        ),
    ] = "narrow",
    rows: Annotated[int, typer.Option(help="Number of rows the robot works.")] = 8,
    row_length: Annotated[
        str, typer.Option(help="Row length in metres (12 to 5000), or a range to draw from.")
    ] = "60-100",
    origin: Annotated[
        str, typer.Option(help="LAT,LON of the field (southern hemisphere works too).")
    ] = f"{CHAMPAGNE[0]},{CHAMPAGNE[1]}",
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the scene, the drive and every sensor's noise.")
    ] = 0,
    format: Annotated[
        LogFormat,
        typer.Option("--format", help="Log format: MCAP (ROS 2 or ROS 1 messages), bag, rosbag2."),
    ] = "mcap",
    storage: Annotated[
        Storage | None, typer.Option(help="The rosbag2 storage plugin [sqlite3].")
    ] = None,
    sensor: Annotated[
        Sensor,
        typer.Option(
            help="The LiDAR: its beams, range, noise, mount and ROS driver "
            "(Ouster OS1-16, OS1-64, OS0-32; Velodyne VLP-16; Hesai PandarXT-32)."
        ),
    ] = "os1-16",
    columns: Annotated[
        int | None,
        typer.Option(
            help="LiDAR columns per revolution (OS: 512, 1024, 2048; VLP-16: 900, 1800, 3600; "
            "PandarXT-32: 1000, 2000). Default: the sensor's usual mode."
        ),
    ] = None,
    layout: Annotated[
        Layout | None,
        typer.Option(
            help="Point layout: ouster (ouster-ros, 48 B/point, organized), velodyne "
            "(XYZIRT, 22 B), hesai (26 B), compact (x, y, z, intensity; 16 B, organized). "
            "Default: the sensor driver's own."
        ),
    ] = None,
    mount_pitch: Annotated[
        float | None,
        typer.Option(
            help="How far the LiDAR looks down on its mount (degrees; default: the sensor's)."
        ),
    ] = None,
    gnss_outages: Annotated[
        int, typer.Option(help="Number of RTK-float / no-fix episodes (4-8 s each).")
    ] = 0,
    gnss_rate: Annotated[float, typer.Option(help="GNSS fix rate, 1 to 20 Hz.")] = 10.0,
    rtk_episodes: Annotated[
        int,
        typer.Option(
            help="Number of RTK float (0.1-0.5 m) and single-point (1-3 m) episodes, alternating."
        ),
    ] = 0,
    gnss_driver: Annotated[
        GnssDriver,
        typer.Option(
            help="How fixes report status and covariance: ublox (float -> status 0), "
            "septentrio (float -> 2, known covariance), nmea (float -> 2, (hdop*epe)^2)."
        ),
    ] = "ublox",
    faults: Annotated[
        str | None,
        typer.Option(
            help="Sensor faults, comma-separated or all: occlusion (a sector blocked), dust "
            "(spurious near returns), rain (sparse drop-outs), dropout (nothing returns), "
            "tilt (the sensor knocked off its mount). Each once per in-row pass of "
            "--condition-rows; truth.parquet and simulation.json mark them."
        ),
    ] = None,
    obstacles: Annotated[
        str | None,
        typer.Option(help="Obstacles in the row, comma-separated or all: person, bin, vehicle."),
    ] = None,
    condition_rows: Annotated[
        ConditionRows,
        typer.Option(
            help="Where faults and obstacles happen: the test rows' passes, or all rows'."
        ),
    ] = "test",
    spacing: Annotated[
        float | None,
        typer.Option(
            min=1.0, max=3.5, help="Row spacing in metres (1.0-3.5) instead of the kind's draw."
        ),
    ] = None,
    canopy: Annotated[
        float | None,
        typer.Option(
            min=0, max=1, help="Canopy from 0 (leafless winter vines) to 1 (full summer canopy)."
        ),
    ] = None,
    missing_vines: Annotated[
        float | None,
        typer.Option(min=0, max=0.5, help="Share of missing vines (0-0.5) instead of 3-8 %."),
    ] = None,
    long_gaps: Annotated[
        int, typer.Option(help="Stretches of 2-6 m without vines, per vine row.")
    ] = 0,
    slope: Annotated[float, typer.Option(help="Ground slope along the rows (degrees).")] = 0.0,
    cross_slope: Annotated[
        float, typer.Option(help="Ground slope across the rows (degrees).")
    ] = 0.0,
    bend: Annotated[
        float,
        typer.Option(help="Largest lateral excursion of the bending rows from straight (m)."),
    ] = 0.0,
    survey_error: Annotated[
        float,
        typer.Option(help="How far each surveyed row end point in field.geojson is off (m)."),
    ] = 0.0,
    duration: Annotated[
        float | None,
        typer.Option(min=0.1, help="Stop the run after this many seconds."),
    ] = None,
    lidar_lever: Annotated[
        str | None, typer.Option(help="LiDAR position x,y,z in base_link (m).")
    ] = None,
    antenna_lever: Annotated[
        str | None, typer.Option(help="GNSS antenna position x,y,z in base_link (m).")
    ] = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Simulate a vineyard run (spinning LiDAR, RTK GNSS, U-turns) and write it as a real log."""
    from agrilog.simulation.conditions import FAULT_KINDS, OBSTACLE_KINDS
    from agrilog.simulation.simulate import SimulationConfig, simulate

    quiet = quiet or as_json
    if storage is not None and format != "rosbag2":
        raise typer.BadParameter(
            f"{storage!r} is a rosbag2 storage plugin; pass --format rosbag2 with it",
            param_hint="--storage",
        )
    with reported_errors():
        lat, lon = floats(origin, 2, "LAT,LON", "--origin")
        config = SimulationConfig(
            vineyard=vineyard,  # type: ignore[arg-type]
            rows=rows,
            row_length=span(row_length, "--row-length"),
            origin=(lat, lon),
            seed=seed,
            format=format,  # type: ignore[arg-type]
            storage=storage or "sqlite3",
            sensor=sensor,
            columns=columns,
            layout=layout,
            mount_pitch_deg=mount_pitch,
            gnss_outages=gnss_outages,
            gnss_rate_hz=gnss_rate,
            rtk_episodes=rtk_episodes,
            gnss_driver=gnss_driver,
            faults=_kinds(faults, FAULT_KINDS, "--faults"),
            obstacles=_kinds(obstacles, OBSTACLE_KINDS, "--obstacles"),
            condition_rows=condition_rows,
            bend_m=bend,
            spacing_m=spacing,
            canopy=canopy,
            missing_vines=missing_vines,
            long_gaps=long_gaps,
            slope_deg=slope,
            cross_slope_deg=cross_slope,
            survey_error_m=survey_error,
            max_duration_s=duration,
            lidar_lever=floats(lidar_lever, 3, "x,y,z", "--lidar-lever") if lidar_lever else None,  # type: ignore[arg-type]
            antenna_lever=floats(antenna_lever, 3, "x,y,z", "--antenna-lever")
            if antenna_lever
            else None,  # type: ignore[arg-type]
        )
        with usage_errors():  # each check names its option: exit 2, as a range's
            config.check()
        with progress_bar("simulating clouds", enabled=not quiet) as progress:
            result = simulate(config, out, force=force, progress=progress)
    if as_json:
        print_json(simulation_json(result, config))
    else:
        console.print(
            f"[green]wrote[/] {result.log} ({result.clouds} clouds, {result.duration_s:.0f} s, "
            f"{config.vineyard if config.vineyard == 'orchard' else config.vineyard + ' vineyard'}, row spacing {result.vineyard.spacing:.2f} m, "
            f"{config.sensor})"
        )
        description = result.out_dir / "simulation.json"
        console.print(f"      {result.field}\n      {result.truth}\n      {description}")
    if result.clouds == 0:  # the log is written whole, as with every exit 3
        exit_empty(f"{result.log}: no cloud in {result.duration_s:g} s: give a longer --duration")


def _kinds(text: str | None, known: tuple[str, ...], option: str) -> tuple[str, ...]:
    """`--faults` / `--obstacles` as kinds; one not listed is a usage error, as a choice is."""
    from agrilog.simulation.conditions import parse_kinds

    with usage_errors():
        return parse_kinds(text, known, option)


def simulation_json(result: SimulationResult, config: SimulationConfig) -> dict[str, Any]:
    """`simulate --json` (schemas/cli-simulate.schema.json)."""
    vineyard = config.vineyard
    return {
        "sensor": config.sensor,
        "log": str(result.log),
        "field": str(result.field),
        "truth": str(result.truth),
        "clouds": result.clouds,
        "duration_s": result.duration_s,
        "vineyard": vineyard,
        "row_spacing_m": result.vineyard.spacing,
        "conditions": [
            {
                "category": c.category,
                "kind": c.kind,
                "row_id": c.row_id,
                "start_s": round(c.start_s, 3),
                "end_s": round(c.end_s, 3),
            }
            for c in result.conditions
        ],
    }
