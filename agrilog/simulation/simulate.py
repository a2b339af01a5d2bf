"""Simulate a vineyard run and write it as a real log, with its field and ground truth.

`simulate(config, out_dir)` writes into `out_dir`:
- the log (`run.mcap`, `run.bag` or a rosbag2 directory `run/`),
- `field.geojson`: the worked rows as WGS84 LineStrings with `id`, `role`, `spacing_m`,
- `truth.parquet`: the true pose and in-row state at every cloud stamp,
- `simulation.json`: the configuration and the scene's drawn parameters.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from agrilog import __version__
from agrilog.geo.projection import Projection, utm_projection
from agrilog.logs.layouts import pack_points
from agrilog.logs.messages import (
    BOOL_TYPE,
    CLOUD_TYPE,
    FIX_TYPE,
    IMU_TYPE,
    TF_TYPE,
    MessageFactory,
)
from agrilog.logs.writer import (
    log_path,
    open_log_writer,
    ros_version_of,
)
from agrilog.manifest import atomic_output_dir, validate
from agrilog.progress import ProgressFn
from agrilog.simulation.conditions import (
    Condition,
    place_conditions,
)
from agrilog.simulation.config import CHAMPAGNE, SimulationConfig, topics_of

__all__ = ["CHAMPAGNE", "SimulationConfig", "SimulationResult", "simulate"]
from agrilog.simulation.faults import cast_frame
from agrilog.simulation.fieldfile import field_geojson, survey_errors
from agrilog.simulation.gnss import (
    RtkEpisode,
    draw_episodes,
    driver_report,
    episode_at,
    quality_at,
)
from agrilog.simulation.lidar import LidarModel
from agrilog.simulation.mount import Mount, revolution
from agrilog.simulation.scene import Vineyard, make_vineyard
from agrilog.simulation.sensors import Clock, event_order, gnss_reading, outage_episodes
from agrilog.simulation.trajectory import Trajectory, plan_trajectory
from agrilog.simulation.truth import BASE_ALT_M, rotate, truth_row

HEADING_SIGMA = np.radians(0.1)  # dual-antenna heading on a 1 m baseline


@dataclass(frozen=True)
class SimulationResult:
    """What `simulate` wrote, for the CLI and the tests."""

    out_dir: Path
    log: Path
    field: Path
    truth: Path
    clouds: int
    duration_s: float
    vineyard: Vineyard = field(repr=False)
    conditions: tuple[Condition, ...] = ()


def simulate(
    config: SimulationConfig,
    out_dir: Path,
    *,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> SimulationResult:
    """Simulate the run described by `config` and write it into `out_dir` (atomically)."""
    config.check()
    rng = np.random.default_rng(config.seed)
    # The field's imperfections draw from their own stream: the same seed with and without
    # them gives the same scene, drive and sensor noise.
    imperfections = np.random.default_rng([config.seed, 1])
    projection = utm_projection(*config.origin)
    ox, oy = projection.to_xy(np.array(config.origin[1]), np.array(config.origin[0]))
    vineyard = make_vineyard(
        config.vineyard,
        config.rows,
        config.row_length,
        rng,
        (float(ox), float(oy)),
        bend_m=config.bend_m,
        bend_rng=imperfections,
        variety=config.variety(),
    )
    survey = survey_errors(imperfections, vineyard, config.survey_error_m)
    trajectory = plan_trajectory(vineyard, rng)
    duration = (
        trajectory.duration
        if config.max_duration_s is None
        else min(trajectory.duration, config.max_duration_s)
    )
    lidar_lever, antenna_lever = config.resolved_levers()
    # Faults and obstacles draw from a third stream, placement and effects alike.
    condition_rng = np.random.default_rng([config.seed, 2])
    conditions = place_conditions(
        condition_rng,
        vineyard,
        trajectory,
        faults=config.faults,
        obstacles=config.obstacles,
        rows=config.condition_rows,
        lidar_x=lidar_lever[0],
        duration=duration,
    )
    gnss_rng = np.random.default_rng([config.seed, 3])  # RTK episodes and driver reports
    episodes = draw_episodes(gnss_rng, config.rtk_episodes, duration)
    factory = MessageFactory.for_ros(ros_version_of(config.format))

    with atomic_output_dir(out_dir, force=force, manifest="simulation.json") as staging:
        log = log_path(staging, config.format)
        writer = open_log_writer(log, config.format, factory, config.storage)
        try:
            truth = _write_log(
                config,
                vineyard,
                trajectory=trajectory,
                projection=projection,
                duration=duration,
                lidar_lever=lidar_lever,
                antenna_lever=antenna_lever,
                factory=factory,
                writer=writer,
                rng=rng,
                conditions=conditions,
                condition_rng=condition_rng,
                episodes=episodes,
                gnss_rng=gnss_rng,
                progress=progress,
            )
        finally:
            writer.close()
        (staging / "field.geojson").write_text(
            json.dumps(field_geojson(vineyard, projection, survey), indent=1) + "\n"
        )
        truth.to_parquet(staging / "truth.parquet", index=False)
        description = {
            "agrilog_version": __version__,
            "config": asdict(config),
            "crs_epsg": projection.epsg,
            "spacing_m": vineyard.spacing,
            "bearing_rad": vineyard.bearing,
            "lidar_lever_m": lidar_lever,
            "antenna_lever_m": antenna_lever,
            "bend": asdict(vineyard.bend),
            "survey_errors_m": {
                row.row_id: np.round(error, 4).tolist()
                for row, error in zip(vineyard.worked_rows, survey, strict=True)
            },
            "duration_s": duration,
            "conditions": [
                c.describe(lambda t: round(t * 1e9) + config.start_time_ns) for c in conditions
            ],
            "gnss": {
                "rate_hz": config.gnss_rate_hz,
                "driver": config.gnss_driver,
                "episodes": [e.describe() for e in episodes],
            },
            "sensor": config.sensor,
            "columns": config.resolved_columns(),
            "layout": config.resolved_layout().name,
            "mount_pitch_deg": config.resolved_pitch_deg(),
            "topics": {k: v[0] for k, v in topics_of(config.profile()).items()},
        }
        validate(json.loads(json.dumps(description)), "simulation", where="simulation.json")
        (staging / "simulation.json").write_text(json.dumps(description, indent=2) + "\n")
    return SimulationResult(
        out_dir=out_dir,
        log=log_path(out_dir, config.format),
        field=out_dir / "field.geojson",
        truth=out_dir / "truth.parquet",
        clouds=len(truth),
        conditions=tuple(conditions),
        duration_s=duration,
        vineyard=vineyard,
    )


def _write_log(
    config: SimulationConfig,
    vineyard: Vineyard,
    *,
    trajectory: Trajectory,
    projection: Projection,
    duration: float,
    lidar_lever: tuple[float, float, float],
    antenna_lever: tuple[float, float, float],
    factory: MessageFactory,
    writer,
    rng: np.random.Generator,
    conditions: list[Condition],
    condition_rng: np.random.Generator,
    episodes: list[RtkEpisode],
    gnss_rng: np.random.Generator,
    progress: ProgressFn | None,
) -> pd.DataFrame:
    t0 = config.start_time_ns
    ns = lambda seconds: round(seconds * 1e9) + t0  # noqa: E731
    topics = topics_of(config.profile())
    for topic, msgtype in topics.values():
        writer.add_topic(topic, msgtype)

    lidar = Clock(rng, config.lidar_rate_hz, 0.05, duration - 0.2, latency=0.108)
    gnss = Clock(rng, config.gnss_rate_hz, 0.037, duration, latency=0.03)
    heading = Clock(rng, config.heading_rate_hz, 0.011, duration, latency=0.02)
    outages = outage_episodes(rng, config.gnss_outages, duration)
    events = event_order(ns, lidar, gnss, heading)
    profile = config.profile()
    model = LidarModel(
        columns=config.resolved_columns(),
        elevations_deg=profile.elevations_deg,
        max_range=profile.max_range_m,
        min_range=profile.min_range_m,
        range_sigma=profile.range_sigma_m,
    )
    mount = Mount.of(profile, config.resolved_pitch_deg())
    local = model.directions()  # the sensor's own frame (os_sensor for an Ouster)
    cast_directions = mount.to_base(local)  # base_link axes, the mount's pitch applied
    layout = config.resolved_layout()
    col_time = (np.arange(model.columns) * (1e9 / config.lidar_rate_hz / model.columns)).astype(
        np.uint32
    )
    firing_rows = profile.firing_rows()
    rows_by_index = {k: r.row_id for k, r in enumerate(vineyard.worked_rows)}
    truth: list[dict] = []

    def grid_pose(times: np.ndarray) -> dict[str, np.ndarray]:
        p = trajectory.at(times)
        x, y = vineyard.to_grid(p["u"], p["v"])
        p["x"], p["y"], p["grid_yaw"] = x, y, p["yaw"] + vineyard.bearing
        p["ground"] = vineyard.ground(p["u"], p["v"])
        p["plane"] = vineyard.plane(p["u"], p["v"])  # the slope: altitudes add it
        return p

    gnss_pose = grid_pose(gnss.t)
    ax, ay = rotate(gnss_pose["grid_yaw"], antenna_lever[0], antenna_lever[1])
    ant_x, ant_y = gnss_pose["x"] + ax, gnss_pose["y"] + ay
    heading_pose = grid_pose(heading.t)
    hx, hy = heading_pose["x"], heading_pose["y"]
    h_lon, h_lat = projection.to_lonlat(hx, hy)
    enu_yaw = projection.enu_yaw(heading_pose["grid_yaw"], h_lon, h_lat)
    float_walk = np.cumsum(rng.normal(0, 0.02, (gnss.t.size, 2)), axis=0)
    cloud_total = lidar.t.size

    for log_time, kind, i in events:
        if kind == "tf":
            links = [
                *mount.links(profile, lidar_lever),
                ("base_link", "gnss_link", antenna_lever, 0.0),
            ]
            writer.write(
                topics["tf"][0], t0, factory.serialize(factory.tf_static(t0, links), TF_TYPE)
            )
        elif kind == "fix":
            status, sigma_h, sigma_v, east, north = gnss_reading(
                rng,
                float(gnss.t[i]),
                east=ant_x[i],
                north=ant_y[i],
                outages=outages,
                float_walk=float_walk[i],
            )
            alt = BASE_ALT_M + gnss_pose["ground"][i] + antenna_lever[2] + rng.normal(0, sigma_v)
            alt += gnss_pose["plane"][i]
            t_fix = float(gnss.t[i])
            episode, cov_type = episode_at(episodes, t_fix), None
            if episode is not None or (config.gnss_driver != "ublox" and status == 2):
                quality = "fixed" if episode is None else episode.quality
                if episode is not None:
                    de, dn = episode.offset(t_fix)
                    east, north = ant_x[i] + de, ant_y[i] + dn
                    sigma_h, sigma_v = episode.sigma_m, 2 * episode.sigma_m
                    alt += gnss_rng.normal(0, sigma_v)
                report = driver_report(config.gnss_driver, quality, sigma_h, sigma_v, gnss_rng)
                status, sigma_h, sigma_v = report.status, report.sigma_h, report.sigma_v
                cov_type = report.covariance_type
            lon, lat = projection.to_lonlat(np.array(east), np.array(north))
            msg = factory.fix(
                ns(gnss.t[i]),
                "gnss_link",
                float(lat),
                float(lon),
                float(alt),
                status=status,
                sigma_h=sigma_h,
                sigma_v=sigma_v,
                seq=i,
                covariance_type=cov_type,
            )
            writer.write(topics["fix"][0], log_time, factory.serialize(msg, FIX_TYPE))
        elif kind == "flag":
            writer.write(
                topics["flag"][0],
                log_time,
                factory.serialize(factory.flag(gnss_pose["in_row"][i]), BOOL_TYPE),
            )
        elif kind == "heading":
            yaw = float(enu_yaw[i] + rng.normal(0, HEADING_SIGMA))
            yaw = float(np.angle(np.exp(1j * yaw)))
            msg = factory.imu(ns(heading.t[i]), "gnss_link", yaw, HEADING_SIGMA, seq=i)
            writer.write(topics["heading"][0], log_time, factory.serialize(msg, IMU_TYPE))
        else:
            pose = grid_pose(np.array([lidar.t[i]]))
            field_yaw = float(pose["yaw"][0])
            lu, lv = rotate(np.array(field_yaw), lidar_lever[0], lidar_lever[1])
            base_z = float(pose["ground"][0])
            ox, oy, oz = mount.lidar_offset
            lox, loy = rotate(np.array(field_yaw), ox, oy)
            origin = np.array(
                [pose["u"][0] + lu + lox, pose["v"][0] + lv + loy, base_z + lidar_lever[2] + oz]
            )
            active = [c for c in conditions if c.active(float(lidar.t[i]))]
            scan = cast_frame(
                vineyard,
                model,
                origin,
                field_yaw,
                directions=cast_directions,
                local=local,
                active=active,
                rng=rng,
                condition_rng=condition_rng,
            )
            scan_frame = revolution(
                scan, local, mount, col_time, firing_rows, stamp_s=ns(lidar.t[i]) / 1e9
            )
            points, height, width = pack_points(layout, scan_frame)
            msg = factory.cloud(
                ns(lidar.t[i]),
                profile.frame,
                points,
                height,
                width,
                seq=i,
                is_dense=not layout.organized,
            )
            writer.write(topics["cloud"][0], log_time, factory.serialize(msg, CLOUD_TYPE))
            truth.append(
                truth_row(
                    vineyard,
                    pose,
                    scan,
                    index=i,
                    stamp_ns=ns(lidar.t[i]),
                    origin=origin,
                    lidar_lever=lidar_lever,
                    rows_by_index=rows_by_index,
                    active=active,
                    gnss_quality=quality_at(float(lidar.t[i]), episodes, outages),
                )
            )
            if progress is not None:
                progress(i + 1, cloud_total)
    return pd.DataFrame(truth)
