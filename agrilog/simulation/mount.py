"""Where the LiDAR sits on the robot, and a cast scan turned into the cloud's own frame.

An Ouster publishes in os_lidar, turned 180 degrees about z from os_sensor and 36.18 mm above
it (ouster-sdk's lidar_to_sensor_transform); other drivers publish in the sensor's own frame.
A mount may look down (`pitch`); `/tf_static` carries that, so ingest turns it back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrilog.logs.layouts import Revolution
from agrilog.simulation.lidar import REFLECTIVITY, Scan
from agrilog.simulation.profiles import SensorProfile

OS_LIDAR_Z = 0.03618  # os_sensor -> os_lidar offset of an OS1 (ouster-sdk metadata)


@dataclass(frozen=True)
class Mount:
    """How the LiDAR sits on base_link: its pitch and, for an Ouster, os_sensor -> os_lidar."""

    rotation: np.ndarray | None  # sensor -> base_link axes; None when level
    quaternion: tuple[float, float, float, float] | None
    lidar_offset: tuple[float, float, float]  # the cloud frame's origin from the mount, base axes
    flip: bool  # the cloud frame is turned 180 degrees about z (os_lidar)

    @classmethod
    def of(cls, profile: SensorProfile, pitch_deg: float) -> Mount:
        """The mount of `profile`, looking `pitch_deg` down."""
        lift = (0.0, 0.0, OS_LIDAR_Z) if profile.ouster_frames else (0.0, 0.0, 0.0)
        if pitch_deg == 0.0:
            return cls(None, None, lift, profile.ouster_frames)
        from scipy.spatial.transform import Rotation

        turn = Rotation.from_euler("y", pitch_deg, degrees=True)  # positive looks down
        offset = tuple(float(c) for c in turn.apply(lift))
        quat = tuple(float(q) for q in turn.as_quat())
        return cls(turn.as_matrix(), quat, offset, profile.ouster_frames)  # type: ignore[arg-type]

    def to_base(self, directions: np.ndarray) -> np.ndarray:
        """Sensor-frame ray directions in base_link axes."""
        return directions if self.rotation is None else directions @ self.rotation.T

    def links(
        self, profile: SensorProfile, lever: tuple[float, float, float]
    ) -> list[tuple[str, str, tuple[float, float, float], object]]:
        """The /tf_static links from base_link to the cloud's frame."""
        turn = 0.0 if self.quaternion is None else self.quaternion
        if profile.ouster_frames:
            return [
                ("base_link", "os_sensor", lever, turn),
                ("os_sensor", "os_lidar", (0.0, 0.0, OS_LIDAR_Z), np.pi),
            ]
        return [("base_link", profile.frame, lever, turn)]


def revolution(
    scan: Scan,
    local: np.ndarray,
    mount: Mount,
    col_time: np.ndarray,
    firing_rows: np.ndarray,
    *,
    stamp_s: float,
) -> Revolution:
    """The scan in the cloud's frame (os_lidar is turned 180 degrees about z from os_sensor)."""
    r = scan.ranges
    # Unary minus, as a driver turning the frame would: it flips NaN's sign bit too.
    horizontal = -r if mount.flip else r
    xyz = np.stack(
        [horizontal * local[..., 0], horizontal * local[..., 1], r * local[..., 2]], axis=-1
    )
    reflect = REFLECTIVITY[scan.kind]
    with np.errstate(invalid="ignore"):
        intensity = np.where(np.isfinite(r), reflect * 40.0 / np.maximum(r, 1.0), 0.0)
    return Revolution(
        xyz=xyz,
        ranges=r,
        intensity=intensity,
        reflectivity=reflect,
        column_time_ns=col_time,
        stamp_s=stamp_s,
        firing_rows=firing_rows,
    )
