"""The spinning LiDARs the simulator can fly: beam layout, range, noise, mount and ROS driver.

One frozen dataclass per sensor, the facts in one place. Sources: beam elevations of the Ouster
units are per-unit calibrations from ouster-sdk's test metadata (OS1-16:
`1_14_beta_os1-991937000062-16A0_legacy.json`, OS1-64: `1_12_os1-991937000062-64_legacy.json`,
OS0-32: `pcaps/OS-0-32-U1_v2.2.0_1024x10.json`); the VLP-16's from the velodyne driver's
`VLP16db.yaml`; driver layouts from ouster-ros `os_point.h`, velodyne_pointcloud
`pointcloudXYZIRT.cc` and HesaiLidar_ROS_2.0 `source_driver_ros2.hpp` (see
../shared/reference/sensors-and-fields.md). What no source was found for is marked
*unverified* beside the value: the ranges and noise of the OS0 and PandarXT-32 (datasheet
values as commonly quoted), the Pandar's beam table (uniform 1 degree steps) and ring order,
and every mount (typical robot mounts, chosen for variety, not measured).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrilog.errors import ConfigError

# OS1-16 gen 1: +14.8 to -16.86 degrees in equal steps (ouster-sdk 16A0 metadata).
OS1_16_ELEVATIONS = tuple(float(a) for a in np.linspace(14.8, -16.86, 16))
# OS1-64 gen 1, one unit's calibration (ouster-sdk 1_12 ...-64 legacy metadata), top to bottom.
OS1_64_ELEVATIONS = (
    16.509, 15.91, 15.345, 14.799, 14.329, 13.747, 13.185, 12.648, 12.192, 11.624, 11.081,
    10.537, 10.083, 9.525, 8.97, 8.442, 7.984, 7.429, 6.892, 6.357, 5.899, 5.349, 4.811,
    4.262, 3.828, 3.257, 2.726, 2.183, 1.733, 1.186, 0.64, 0.1, -0.349, -0.893, -1.499,
    -1.991, -2.444, -2.983, -3.532, -4.079, -4.53, -5.065, -5.642, -6.168, -6.616, -7.179,
    -7.708, -8.275, -8.707, -9.248, -9.8, -10.373, -10.836, -11.368, -11.92, -12.489,
    -12.966, -13.516, -14.077, -14.658, -15.121, -15.684, -16.238, -16.858,
)  # fmt: skip
# OS0-32 uniform (U1), 90 degree field of view (ouster-sdk OS-0-32-U1 v2.2.0 metadata).
OS0_32_ELEVATIONS = (
    43.88, 40.9, 37.94, 34.98, 32.06, 29.16, 26.25, 23.37, 20.51, 17.66, 14.81, 11.99, 9.17,
    6.35, 3.55, 0.72, -2.09, -4.9, -7.72, -10.55, -13.38, -16.22, -19.06, -21.92, -24.79,
    -27.68, -30.58, -33.49, -36.43, -39.39, -42.38, -45.4,
)  # fmt: skip
# VLP-16: -15 to +15 in 2 degree steps; listed top to bottom like the others.
VLP16_ELEVATIONS = tuple(float(a) for a in np.arange(15, -16, -2))
# The VLP-16 fires its lasers interleaved: laser id k points at -15, +1, -13, +3, ... degrees.
VLP16_FIRING_ELEVATIONS = tuple(float(-15 + k if k % 2 == 0 else k) for k in range(16))
# PandarXT-32: +15 to -16 degrees in 1 degree steps (datasheet; unverified per-unit table).
PANDAR_XT32_ELEVATIONS = tuple(float(a) for a in np.arange(15, -17, -1))

Mount = tuple[float, float, float]


@dataclass(frozen=True)
class SensorProfile:
    """One LiDAR as the simulator casts it and as its ROS driver publishes it.

    `elevations_deg` lists the beams from the top one down: the rows of the organized image.
    `layout` names the driver's point layout in `agrilog.logs.layouts`; `frame` the cloud's
    frame_id, `topic` its default topic. `mounts` are where the LiDAR sits in base_link on a
    straddle robot (narrow rows) and on an inter-row robot (wide rows and orchards), and
    `mount_pitch_deg` how far it looks down.
    """

    name: str
    description: str
    elevations_deg: tuple[float, ...]
    columns: tuple[int, ...]  # the columns per revolution the sensor can be set to
    default_columns: int
    rate_hz: float
    min_range_m: float
    max_range_m: float
    range_sigma_m: float
    layout: str
    topic: str
    frame: str
    mounts: dict[str, Mount]
    mount_pitch_deg: float = 0.0
    # An Ouster publishes in os_lidar: 180 degrees about z from os_sensor, 36.18 mm above it.
    ouster_frames: bool = False
    firing_elevations_deg: tuple[float, ...] | None = None  # order within a column, if not top-down

    @property
    def beams(self) -> int:
        """Number of beams (rows of the organized cloud)."""
        return len(self.elevations_deg)

    def mount(self, kind: str) -> Mount:
        """Where the sensor sits on the robot that works fields of `kind`."""
        return self.mounts["narrow" if kind == "narrow" else "wide"]

    def firing_rows(self) -> np.ndarray:
        """Row index (top = 0) of each beam in the order the sensor fires them in a column."""
        if self.firing_elevations_deg is None:
            return np.arange(self.beams)
        top_down = np.asarray(self.elevations_deg)
        return np.array([int(np.argmin(np.abs(top_down - e))) for e in self.firing_elevations_deg])


OUSTER_MOUNTS = {"narrow": (0.9, 0.0, 2.3), "wide": (0.7, 0.0, 1.3)}

PROFILES: dict[str, SensorProfile] = {
    p.name: p
    for p in (
        SensorProfile(
            name="os1-16",
            description="Ouster OS1-16 gen 1, 33 degrees vertical, ouster-ros",
            elevations_deg=OS1_16_ELEVATIONS,
            columns=(512, 1024, 2048),
            default_columns=1024,
            rate_hz=10.0,
            min_range_m=0.8,  # gen-1 datasheet
            max_range_m=100.0,
            range_sigma_m=0.025,  # between the datasheet's 1.5 cm (SNR>250) and 3 cm (SNR 100)
            layout="ouster",
            topic="/ouster/points",
            frame="os_lidar",
            mounts=OUSTER_MOUNTS,
            ouster_frames=True,
        ),
        SensorProfile(
            name="os1-64",
            description="Ouster OS1-64 gen 1, 33 degrees vertical, ouster-ros",
            elevations_deg=OS1_64_ELEVATIONS,
            columns=(512, 1024, 2048),
            default_columns=1024,
            rate_hz=10.0,
            min_range_m=0.8,
            max_range_m=100.0,
            range_sigma_m=0.025,
            layout="ouster",
            topic="/ouster/points",
            frame="os_lidar",
            mounts={"narrow": (0.9, 0.0, 2.2), "wide": (0.7, 0.0, 1.2)},  # unverified
            mount_pitch_deg=2.0,  # unverified
            ouster_frames=True,
        ),
        SensorProfile(
            name="os0-32",
            description="Ouster OS0-32 uniform, 90 degrees vertical, ouster-ros",
            elevations_deg=OS0_32_ELEVATIONS,
            columns=(512, 1024, 2048),
            default_columns=1024,
            rate_hz=10.0,
            min_range_m=0.3,  # unverified (OS0 datasheet as quoted)
            max_range_m=50.0,  # unverified
            range_sigma_m=0.03,  # unverified
            layout="ouster",
            topic="/ouster/points",
            frame="os_lidar",
            mounts={"narrow": (1.0, 0.0, 1.9), "wide": (0.8, 0.0, 0.9)},  # unverified
            ouster_frames=True,
        ),
        SensorProfile(
            name="vlp-16",
            description="Velodyne VLP-16, 30 degrees vertical, velodyne_pointcloud XYZIRT",
            elevations_deg=VLP16_ELEVATIONS,
            # 0.4, 0.2 and 0.1 degree steps (the 20, 10 and 5 Hz resolutions), here all at 10 Hz
            columns=(900, 1800, 3600),
            default_columns=1800,
            rate_hz=10.0,
            min_range_m=0.9,  # velodyne issue #60
            max_range_m=100.0,
            range_sigma_m=0.02,  # the datasheet's +-3 cm accuracy read as about 2 cm 1-sigma
            layout="velodyne",
            topic="/velodyne_points",
            frame="velodyne",
            mounts={"narrow": (0.9, 0.0, 2.3), "wide": (0.6, 0.0, 1.1)},  # unverified
            mount_pitch_deg=8.0,  # looking down to see the near canopy; unverified
            firing_elevations_deg=VLP16_FIRING_ELEVATIONS,
        ),
        SensorProfile(
            name="pandar-xt32",
            description="Hesai PandarXT-32, 31 degrees vertical, hesai_ros_driver",
            elevations_deg=PANDAR_XT32_ELEVATIONS,
            columns=(1000, 2000),  # 0.36 and 0.18 degree steps (0.18 at 10 Hz; unverified)
            default_columns=2000,
            rate_hz=10.0,
            min_range_m=0.05,  # unverified (datasheet as quoted)
            max_range_m=120.0,  # unverified
            range_sigma_m=0.01,  # unverified: +-1 cm accuracy, 0.5 cm precision quoted
            layout="hesai",
            topic="/lidar_points",
            frame="hesai_lidar",
            mounts={"narrow": (0.9, 0.0, 2.1), "wide": (0.7, 0.0, 1.4)},  # unverified
            mount_pitch_deg=3.0,  # unverified
        ),
    )
}
SENSORS: tuple[str, ...] = tuple(PROFILES)
DEFAULT_SENSOR = "os1-16"


def sensor_profile(name: str) -> SensorProfile:
    """The profile of `--sensor NAME`, or a ConfigError listing the known ones."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(f"--sensor {name!r}: expected one of {', '.join(SENSORS)}") from None
