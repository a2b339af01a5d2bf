"""GNSS row tracking: the pose's deviation from the row's georeferenced line.

This is what a GNSS-only navigation steers by, and it is only as good as the map: a surveyed
end point that is off, or a row that bends between its end points, moves the line the robot is
kept on. Conventions as in `tracking`: the line's direction is taken the way the robot faces,
lateral is positive to its left, heading is the robot's yaw minus the line's direction. The line
may be a polyline; beyond its ends it is extended along its end segments.
"""

from __future__ import annotations

import numpy as np
import shapely

from agrilog.geo.field import Row


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(angle, float)))


def gnss_deviation(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, row: Row
) -> tuple[np.ndarray, np.ndarray]:
    """(lateral_m, heading_rad) of base_link poses (grid x, y, yaw) from the row's line."""
    x, y, yaw = (np.asarray(a, float) for a in (x, y, yaw))
    line = row.line
    along = shapely.line_locate_point(line, shapely.points(x, y))
    # The local direction of the line: a short chord around the foot of the perpendicular.
    step = min(0.5, line.length / 4)
    a = shapely.get_coordinates(
        shapely.line_interpolate_point(line, np.clip(along - step, 0, None))
    )
    b = shapely.get_coordinates(
        shapely.line_interpolate_point(line, np.clip(along + step, None, line.length))
    )
    foot = shapely.get_coordinates(shapely.line_interpolate_point(line, along))
    direction = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    backwards = np.cos(yaw - direction) < 0
    direction = np.where(backwards, direction + np.pi, direction)
    # Cross product of the unit direction with foot -> pose: the signed distance, left positive.
    lateral = np.cos(direction) * (y - foot[:, 1]) - np.sin(direction) * (x - foot[:, 0])
    return lateral, wrap_angle(yaw - direction)
