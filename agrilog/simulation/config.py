"""What defines a simulated run: `SimulationConfig`, its checks and the topics it writes."""

from __future__ import annotations

from dataclasses import dataclass

from agrilog.errors import ConfigError
from agrilog.geo.field import MAX_ROW_M
from agrilog.logs.layouts import LAYOUT_NAMES, LAYOUTS, PointLayout
from agrilog.logs.messages import BOOL_TYPE, CLOUD_TYPE, FIX_TYPE, IMU_TYPE, TF_TYPE
from agrilog.logs.writer import LOG_FORMATS, LogFormat
from agrilog.simulation.conditions import CONDITION_ROWS, FAULT_KINDS, OBSTACLE_KINDS
from agrilog.simulation.gnss import GNSS_DRIVERS
from agrilog.simulation.profiles import DEFAULT_SENSOR, SensorProfile, sensor_profile
from agrilog.simulation.scene import VINEYARD_KINDS, FieldVariety, VineyardKind

MAX_ROWS = 200  # a block a robot works in one run: hours of log already
CHAMPAGNE = (49.0608, 3.9408)  # a vineyard slope above Hautvillers, Marne

TOPICS = {
    "cloud": ("/ouster/points", CLOUD_TYPE),
    "fix": ("/gnss/fix", FIX_TYPE),
    "heading": ("/gnss/heading", IMU_TYPE),
    "flag": ("/localization/in_row", BOOL_TYPE),
    "tf": ("/tf_static", TF_TYPE),
}


def topics_of(profile: SensorProfile) -> dict[str, tuple[str, str]]:
    """The run's topics: the sensor's driver names the cloud topic."""
    return {**TOPICS, "cloud": (profile.topic, CLOUD_TYPE)}


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines a simulated run; the same config and seed give the same log."""

    vineyard: VineyardKind = "narrow"
    rows: int = 8
    row_length: tuple[float, float] = (60.0, 100.0)
    origin: tuple[float, float] = CHAMPAGNE
    seed: int = 0
    format: LogFormat = "mcap"
    storage: str = "sqlite3"
    sensor: str = DEFAULT_SENSOR
    columns: int | None = None  # None: the sensor's default
    layout: str | None = None  # None: the sensor driver's own point layout
    mount_pitch_deg: float | None = None  # None: the sensor profile's mount
    gnss_outages: int = 0
    rtk_episodes: int = 0  # RTK float / single episodes (simulation/gnss.py)
    gnss_driver: str = "ublox"  # how the fix's status and covariance are reported
    faults: tuple[str, ...] = ()  # FAULT_KINDS, each once per in-row pass of condition_rows
    obstacles: tuple[str, ...] = ()  # OBSTACLE_KINDS, likewise
    condition_rows: str = "test"  # "test": the test rows' passes; "all": every row's
    bend_m: float = 0.0  # largest lateral excursion of the rows from straight
    spacing_m: float | None = None  # row spacing instead of the kind's draw (1.0-3.5 m)
    canopy: float | None = None  # 0 leafless winter vines .. 1 full summer canopy
    missing_vines: float | None = None  # share of missing vines instead of 3-8 %
    long_gaps: int = 0  # per vine row, stretches of 2-6 m without vines
    slope_deg: float = 0.0  # ground slope along the rows
    cross_slope_deg: float = 0.0  # and across them
    survey_error_m: float = 0.0  # how far each surveyed end point in field.geojson is off
    max_duration_s: float | None = None
    lidar_lever: tuple[float, float, float] | None = None
    antenna_lever: tuple[float, float, float] | None = None
    start_time_ns: int = 1_781_510_400 * 10**9  # 2026-06-15 08:00 UTC
    lidar_rate_hz: float = 10.0
    gnss_rate_hz: float = 10.0
    heading_rate_hz: float = 20.0

    def variety(self) -> FieldVariety:
        """What the options set instead of the field's draw."""
        return FieldVariety(
            spacing_m=self.spacing_m,
            canopy=self.canopy,
            missing=self.missing_vines,
            long_gaps=self.long_gaps,
            slope_deg=self.slope_deg,
            cross_slope_deg=self.cross_slope_deg,
        )

    def profile(self) -> SensorProfile:
        """The LiDAR's profile (`--sensor`)."""
        return sensor_profile(self.sensor)

    def resolved_columns(self) -> int:
        """Columns per revolution: the option, or the sensor's default."""
        return self.columns if self.columns is not None else self.profile().default_columns

    def resolved_layout(self) -> PointLayout:
        """The point layout written: the option, or the sensor driver's own."""
        return LAYOUTS[self.layout if self.layout is not None else self.profile().layout]

    def resolved_pitch_deg(self) -> float:
        """How far the LiDAR looks down on its mount (degrees)."""
        if self.mount_pitch_deg is not None:
            return self.mount_pitch_deg
        return self.profile().mount_pitch_deg

    def resolved_levers(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """LiDAR and antenna positions in base_link; straddle robots stand taller."""
        antenna = (-0.4, 0.0, 2.5) if self.vineyard == "narrow" else (-0.3, 0.0, 1.6)
        lidar = self.profile().mount(self.vineyard)
        return self.lidar_lever or lidar, self.antenna_lever or antenna

    def check(self) -> None:
        """Refuse values that make no run."""
        if self.vineyard not in VINEYARD_KINDS:
            raise ConfigError(f"--vineyard {self.vineyard!r}: expected narrow, wide or orchard")
        lat, lon = self.origin
        if not (-80.0 <= lat <= 84.0 and -180.0 <= lon <= 180.0):
            raise ConfigError(
                f"--origin {lat:g},{lon:g}: expected a latitude of -80 to 84 (the UTM zones') "
                "and a longitude of -180 to 180"
            )
        if self.spacing_m is not None and not 1.0 <= self.spacing_m <= 3.5:
            raise ConfigError(f"--spacing {self.spacing_m}: expected 1.0 to 3.5 m")
        if self.canopy is not None and not 0.0 <= self.canopy <= 1.0:
            raise ConfigError(f"--canopy {self.canopy}: expected 0 (winter) to 1 (summer)")
        if self.missing_vines is not None and not 0.0 <= self.missing_vines <= 0.5:
            raise ConfigError(f"--missing-vines {self.missing_vines}: expected 0 to 0.5")
        if self.long_gaps < 0:
            raise ConfigError(f"--long-gaps {self.long_gaps}: must be 0 or more")
        for name, angle in (("--slope", self.slope_deg), ("--cross-slope", self.cross_slope_deg)):
            if not -20.0 <= angle <= 20.0:
                raise ConfigError(f"{name} {angle}: expected -20 to 20 degrees")
        if self.format not in LOG_FORMATS:
            raise ConfigError(f"--format {self.format!r}: expected one of {', '.join(LOG_FORMATS)}")
        if self.storage not in ("sqlite3", "mcap"):
            raise ConfigError(f"--storage {self.storage!r}: expected sqlite3 or mcap")
        profile = self.profile()
        if self.layout is not None and self.layout not in LAYOUT_NAMES:
            raise ConfigError(
                f"--layout {self.layout!r}: expected one of {', '.join(LAYOUT_NAMES)}"
            )
        if self.resolved_columns() not in profile.columns:
            raise ConfigError(
                f"--columns {self.columns}: the {profile.name} takes "
                + ", ".join(str(c) for c in profile.columns)
            )
        if not -30.0 <= self.resolved_pitch_deg() <= 30.0:
            raise ConfigError(f"--mount-pitch {self.mount_pitch_deg}: expected -30 to 30 degrees")
        if not 1 <= self.rows <= MAX_ROWS:
            raise ConfigError(
                f"--rows {self.rows}: expected 1 to {MAX_ROWS} rows (a larger block is several "
                "runs, as a robot works it)"
            )
        lo, hi = self.row_length
        if not 12.0 <= lo <= hi <= MAX_ROW_M:
            raise ConfigError(
                f"--row-length {lo:g}{'' if lo == hi else f'-{hi:g}'}: rows must be 12 m (two "
                f"5 m shifts) to {MAX_ROW_M:g} m long"
            )
        if not 0.0 <= self.bend_m <= 1.0:
            raise ConfigError(f"--bend {self.bend_m}: expected 0 to 1 m (rows bend slightly)")
        if not 0.0 <= self.survey_error_m <= 2.0:
            raise ConfigError(f"--survey-error {self.survey_error_m}: expected 0 to 2 m")
        for kind in self.faults:
            if kind not in FAULT_KINDS:
                raise ConfigError(f"--faults {kind!r}: expected any of {', '.join(FAULT_KINDS)}")
        for kind in self.obstacles:
            if kind not in OBSTACLE_KINDS:
                raise ConfigError(
                    f"--obstacles {kind!r}: expected any of {', '.join(OBSTACLE_KINDS)}"
                )
        if self.condition_rows not in CONDITION_ROWS:
            raise ConfigError(f"--condition-rows {self.condition_rows!r}: expected test or all")
        if not 1.0 <= self.gnss_rate_hz <= 20.0:
            raise ConfigError(f"--gnss-rate {self.gnss_rate_hz}: expected 1 to 20 Hz")
        if self.gnss_driver not in GNSS_DRIVERS:
            raise ConfigError(
                f"--gnss-driver {self.gnss_driver!r}: expected one of {', '.join(GNSS_DRIVERS)}"
            )
        if self.rtk_episodes < 0:
            raise ConfigError(f"--rtk-episodes {self.rtk_episodes}: must be 0 or more")
        if self.gnss_outages < 0:
            raise ConfigError(f"--gnss-outages {self.gnss_outages}: must be 0 or more")
