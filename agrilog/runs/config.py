"""How ingest reads the logs and which clouds it keeps: shared by ingest and its aligner."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from agrilog.errors import ConfigError
from agrilog.logs.timespan import MAX_POSE_GAP_S, MAX_SPLIT_GAP_S
from agrilog.runs.lane import LANE_HALF_WIDTH_M, LANE_STRIP_M, MAX_STRIPS

DEFAULT_BASE_FRAME = "base_link"
MAX_LEVER_M = 20.0  # a sensor this far from base_link is on another vehicle (or in mm)


@dataclass(frozen=True)
class IngestConfig:
    """How to read the logs and which clouds to keep. Defaults suit an RTK-guided robot."""

    cloud_topic: str | None = None
    fix_topic: str | None = None
    heading_topic: str | None = None
    flag_topic: str | None = None
    heading_from_track: bool = False
    base_frame: str = DEFAULT_BASE_FRAME
    lidar_mount: tuple[float, float, float, float] | None = None  # x, y, z (m), yaw (deg) in base
    antenna_lever: tuple[float, float, float] | None = None  # x, y, z (m) in base
    max_pose_gap_s: float = MAX_POSE_GAP_S
    min_fix_status: int = 2
    max_fix_sigma_m: float = 0.10
    roi_range_m: float = 30.0
    roi_z_m: tuple[float, float] = (-4.0, 4.0)
    min_roi_points: int = 10
    time_source: Literal["header", "log"] = "header"
    # --time-source header given: clouds and fixes whose clocks are seconds apart are warned of,
    # not refused (the user vouches for the stamps)
    trust_stamps: bool = False
    salvage: bool = False
    max_split_gap_s: float = MAX_SPLIT_GAP_S  # longest gap between the split files of one recording
    lane_half_width_m: float = LANE_HALF_WIDTH_M  # half the robot's swept width (runs/lane.py)

    def check(self) -> None:
        """Refuse option values that make no sense."""
        if not self.max_split_gap_s >= 0:
            raise ConfigError(f"--max-split-gap {self.max_split_gap_s}: must be 0 or more")
        if not 0 < self.lane_half_width_m <= MAX_STRIPS * LANE_STRIP_M / 2:
            raise ConfigError(
                f"--lane-half-width {self.lane_half_width_m}: expected more than 0 and at most "
                f"{MAX_STRIPS * LANE_STRIP_M / 2:g} m"
            )
        if self.max_pose_gap_s <= 0:
            raise ConfigError(f"--max-pose-gap {self.max_pose_gap_s}: must be positive")
        if not self.max_fix_sigma_m > 0:
            raise ConfigError(f"--max-fix-sigma {self.max_fix_sigma_m}: must be positive")
        if self.roi_range_m <= 0 or self.roi_z_m[0] >= self.roi_z_m[1]:
            raise ConfigError(
                f"region of interest range {self.roi_range_m}, z {self.roi_z_m} is empty"
            )
        for option, values, lever in (
            ("--lidar-mount", self.lidar_mount or (), (self.lidar_mount or ())[:3]),
            ("--antenna-lever", self.antenna_lever or (), self.antenna_lever or ()),
        ):
            if any(abs(v) > MAX_LEVER_M for v in lever):
                raise ConfigError(
                    f"{option} {','.join(f'{v:g}' for v in values)}: a lever of more than "
                    f"{MAX_LEVER_M:g} m from base_link (metres, not millimetres?)"
                )
        if self.time_source not in ("header", "log"):
            raise ConfigError(f"--time-source {self.time_source!r}: expected header or log")
        if self.min_fix_status not in (-1, 0, 1, 2):
            raise ConfigError(f"--min-fix-status {self.min_fix_status}: expected -1, 0, 1 or 2")
